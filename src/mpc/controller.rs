//! The MPC tracking controller: one QP per control step on the model linearised along the
//! heuristic nominal trajectory, with the GP mean as a constant offset.
//!
//! Input per step: a [`Measurement`] (global pose and body velocities). Output: a [`Command`]
//! (`u_0` of the QP). Owns everything it needs (track, plan, model, GP, QP and solver
//! workspaces), allocated once in [`MpcController::new`]; [`Controller::control`] does not
//! allocate (its timing records are reserved up front, [`MpcController::reserve_steps`]).
//!
//! One step:
//! 1. **State estimate** in Frenet coordinates: the measured position projected onto the centre
//!    line with a [`crate::track::Projector`] seeded at the last foot point (crossovers cannot
//!    capture it), `e_psi = psi - psi_track(s)`, and the arc length unwrapped across the lap
//!    line (`s` keeps growing, so the previous solution stays comparable). Then the loop
//!    delay is compensated: the estimate is predicted `delay_compensation_s` ahead with the
//!    nominal model under the command already sent (without it, the real car's ~0.1 s from
//!    measurement to road wheel makes the yaw mode oscillate on the straight at 70 m/s).
//! 2. **Reference** from the plan, anchored at the car's arc length and advanced in time:
//!    `t_0 = t_plan(s)`, `xref_k = plan(t_0 + k dt)`, `k = 1..N`. The `s` component is the plan's
//!    progress from the car's own `s`, so its weight regulates speed along the plan without
//!    accumulating a lag.
//! 3. **Nominal trajectory** `(x_bar_k, u_bar_k)`: the previous solution shifted one step
//!    (`x_bar_k = x*_{k+1}`, `u_bar_k = u*_{k+1}`, the last repeated), with `x_bar_0` the state
//!    estimate; on the first step (and after `N` consecutive failures) the reference.
//! 4. **GP offset** `mu(z(x_bar_k, u_bar_k))` for every GP output `mpc_<state>` (the paper:
//!    `dvy`, `dyaw_rate`), in units of the state per step, added to `D_k` (constant: the QP
//!    stays a QP).
//! 5. **Linearisation** of the Euler step `x + f(x, u) dt` at every stage with num-dual
//!    ([`Model::linearize_euler`]): `A_k, B_k, D_k`, written in place.
//! 6. **QP** ([`super::qp`]), bounds: track `-(w_r - m) <= e_y <= w_l - m` softened, steering lock,
//!    `a_x` limits (with the power cap `p_max / (m vx_bar)` when the vehicle file has one, and
//!    the friction circle `|a_x| <= sqrt(R^2 - (vx_bar r_bar)^2)`, see
//!    [`MpcConfig::friction_circle`]), and the steering rate `|delta_k - delta_{k-1}| <=
//!    rate_max dt`.
//! 7. **Fallback**: a QP that fails (error, iteration or time limit, numerical trouble) is
//!    counted, and the previous solution shifted one step is applied instead.

use std::time::Instant;

use super::MpcError;
use super::qp::{
    CostWeights, IDX_ACCEL, IDX_STEER, InputVector, MpcQp, NU, NX, QpSettings, QpSolution,
    QpSolver, QpStatus, SoftPenalty, StateVector,
};
use crate::gp::GpModel;
use crate::plan::Plan;
use crate::residual::RESIDUAL_NAMES;
use crate::sim::{Command, Controller, Measurement};
use crate::track::Track;
use crate::vehicle::{Model, VehicleParams};

/// Default loop delay to compensate (s): the real car's (data/effects/default.toml) mean link
/// latency 30 ms, steering delay 10 ms and lag 40 ms.
pub const DEFAULT_DELAY_S: f64 = 0.08;

/// Index of the arc length in the state.
const IDX_S: usize = 5;

/// Settings of the MPC.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcConfig {
    /// Horizon N (steps).
    pub horizon: usize,
    /// Step of the prediction model (s); the controller runs at `1 / dt_s`.
    pub dt_s: f64,
    /// Cost weights (paper: `W = diag(1, 1, 10, 100, 10, 0.1)`, `w_ddelta = 1e4`).
    pub weights: CostWeights,
    /// Softening of the track bounds (`None`: hard bounds, which may make the QP infeasible).
    pub ey_soft: Option<SoftPenalty>,
    /// Distance the CoG keeps from each track edge (m); `None`: half the chassis width.
    pub edge_margin_m: Option<f64>,
    /// Steering-rate limit (rad/s) of the steering-step bound; `None`: the vehicle file's
    /// `limits.steer_rate_max_rad_s`; infinite: no bound.
    pub steer_rate_max_rad_s: Option<f64>,
    /// QP solver settings; the time limit is the budget after which the fallback is used.
    pub qp: QpSettings,
    /// Loop delay the controller compensates (s): the measured state is predicted this far
    /// ahead with the nominal model and the command already sent, before the QP (a command
    /// reaches the road wheels only after the link latency, the actuator delay and lag).
    pub delay_compensation_s: f64,
    /// Combined-acceleration limit of the QP as a fraction of `min(mu) g` (the planner's
    /// friction circle): at every stage `|a_x| <= sqrt(R^2 - a_y^2)` with `a_y = vx r` of the
    /// nominal trajectory, but never tighter than [`MIN_AX_AUTHORITY_M_S2`]. The nominal model
    /// has no combined slip, so without it the MPC brakes at the full `a_x` limit in the middle
    /// of a corner the car already takes at the lateral limit, and the real car spins. `None`:
    /// only the box limits of the vehicle file.
    pub friction_circle: Option<f64>,
}

/// Least `|a_x|` (m/s^2) the friction-circle bound leaves the MPC at any lateral acceleration:
/// a car above the lateral limit must still be able to brake a little (and to hold its speed
/// against drag), or the QP could not correct a speed error at all.
pub const MIN_AX_AUTHORITY_M_S2: f64 = 1.0;

impl Default for MpcConfig {
    /// The paper's settings: N = 30 at 0.05 s, the weights of [`CostWeights::default`], soft
    /// track bounds, and a 25 ms QP budget (half the control period, so the fallback still
    /// answers in time at 20 Hz).
    fn default() -> Self {
        Self {
            horizon: 30,
            dt_s: 0.05,
            weights: CostWeights::default(),
            ey_soft: Some(SoftPenalty::default()),
            edge_margin_m: None,
            steer_rate_max_rad_s: None,
            qp: QpSettings {
                time_limit_s: 0.025,
                ..QpSettings::default()
            },
            delay_compensation_s: DEFAULT_DELAY_S,
            friction_circle: Some(1.0),
        }
    }
}

impl MpcConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), MpcError> {
        let bad = |field: &'static str, value: f64, need: &str| {
            Err(MpcError::InvalidConfig {
                field,
                value,
                need: need.into(),
            })
        };
        if !(1..=500).contains(&self.horizon) {
            return bad(
                "horizon (--horizon)",
                self.horizon as f64,
                "a number of steps in 1..=500 (the paper: 30)",
            );
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0 && self.dt_s <= 1.0) {
            return bad("dt_s", self.dt_s, "a step in seconds, 0 < dt <= 1");
        }
        if let Some(m) = self.edge_margin_m
            && !(m.is_finite() && m >= 0.0)
        {
            return bad("edge_margin_m", m, "a distance in metres >= 0");
        }
        if let Some(r) = self.steer_rate_max_rad_s
            && !(r > 0.0)
        {
            return bad(
                "steer_rate_max_rad_s",
                r,
                "a positive rate in rad/s (infinite: no bound)",
            );
        }
        if let Some(f) = self.friction_circle
            && !(f.is_finite() && f > 0.0 && f <= 2.0)
        {
            return bad(
                "friction_circle (--friction-circle)",
                f,
                "a fraction of mu g in (0, 2] (1: the nominal tyre limit)",
            );
        }
        if !(self.delay_compensation_s.is_finite()
            && (0.0..=1.0).contains(&self.delay_compensation_s))
        {
            return bad(
                "delay_compensation_s (--delay-compensation-s)",
                self.delay_compensation_s,
                "a delay in seconds, 0..=1 (0: none)",
            );
        }
        self.qp.validate()?;
        Ok(())
    }

    /// The settings as JSON (for headers and reports).
    pub fn to_json(&self) -> serde_json::Value {
        let w = &self.weights;
        serde_json::json!({
            "horizon": self.horizon,
            "dt_s": self.dt_s,
            "w_x": w.w_x,
            "w_x_terminal": w.w_x_terminal,
            "w_ddelta": w.w_ddelta,
            "w_u": w.w_u,
            "ey_soft": self.ey_soft.map(|p| serde_json::json!({"l1": p.l1, "l2": p.l2})),
            "edge_margin_m": self.edge_margin_m,
            "steer_rate_max_rad_s": self.steer_rate_max_rad_s,
            "qp_time_limit_s": self.qp.time_limit_s,
            "qp_max_iter": self.qp.max_iter,
            "delay_compensation_s": self.delay_compensation_s,
            "friction_circle": self.friction_circle,
        })
    }
}

/// QP statistics of a run: solve times of every step, slack and failure counts.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct QpStats {
    /// Median solve time (ms).
    pub median_ms: f64,
    /// 99th percentile (nearest rank) of the solve time (ms).
    pub p99_ms: f64,
    /// Longest solve (ms).
    pub max_ms: f64,
    /// Steps whose applied solution had an active track slack (predicted off the bounds).
    pub slack_active_steps: usize,
    /// Steps whose QP failed (error, iteration/time limit, numerical failure): the shifted
    /// previous solution was applied.
    pub failures: usize,
}

/// A quantity of the nominal trajectory a GP may use as a feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Feature {
    /// State component (0..5 of `x`, `s` wrapped to the lap).
    State(usize),
    /// Input component.
    Input(usize),
    /// Input change per second, `(u_k - u_{k-1}) / dt`.
    InputRate(usize),
    /// Centre-line curvature at `s`.
    Kappa,
}

/// Feature names the controller evaluates (residual-table names, plus `a_x` and `kappa`).
const FEATURE_NAMES: [(&str, Feature); 12] = [
    ("vx", Feature::State(0)),
    ("vy", Feature::State(1)),
    ("yaw_rate", Feature::State(2)),
    ("e_psi", Feature::State(3)),
    ("e_y", Feature::State(4)),
    ("s", Feature::State(5)),
    ("steer", Feature::Input(IDX_STEER)),
    ("accel_cmd", Feature::Input(IDX_ACCEL)),
    ("a_x", Feature::Input(IDX_ACCEL)),
    ("steer_rate", Feature::InputRate(IDX_STEER)),
    ("accel_cmd_rate", Feature::InputRate(IDX_ACCEL)),
    ("kappa", Feature::Kappa),
];

/// The GP compensation with its feature map and buffers.
struct Compensation {
    model: GpModel,
    features: Vec<Feature>,
    /// State index each output adds to.
    targets: Vec<usize>,
    /// `N x n_features`, row-major.
    z: Vec<f64>,
    /// `N x n_outputs`, row-major.
    mu: Vec<f64>,
}

impl Compensation {
    fn new(model: GpModel, horizon: usize) -> Result<Self, MpcError> {
        let features = model
            .feature_names()
            .iter()
            .map(|name| {
                FEATURE_NAMES
                    .iter()
                    .find(|(n, _)| n == name)
                    .map(|(_, f)| *f)
                    .ok_or_else(|| MpcError::GpFeature {
                        name: name.clone(),
                        known: FEATURE_NAMES
                            .iter()
                            .map(|(n, _)| *n)
                            .collect::<Vec<_>>()
                            .join(", "),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let targets = model
            .output_names()
            .iter()
            .map(|name| {
                let bare = name.strip_prefix("mpc_").unwrap_or(name);
                if name.starts_with("plan_") {
                    return Err(MpcError::GpOutput { name: name.clone() });
                }
                RESIDUAL_NAMES
                    .iter()
                    .position(|r| *r == bare)
                    .ok_or_else(|| MpcError::GpOutput { name: name.clone() })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (d, o) = (model.n_features(), model.n_outputs());
        Ok(Self {
            model,
            features,
            targets,
            z: vec![0.0; horizon * d],
            mu: vec![0.0; horizon * o],
        })
    }
}

/// The MPC tracking controller (a [`Controller`]).
pub struct MpcController {
    track: Track,
    plan: Plan,
    model: Model,
    config: MpcConfig,
    gp: Option<Compensation>,
    qp: MpcQp,
    solver: QpSolver,
    /// The trajectory being followed (last good solution, shifted after failures).
    applied: QpSolution,
    /// Whether `applied` holds a solution (not only the reference).
    have_solution: bool,
    consecutive_failures: usize,
    // Per-step buffers.
    x_bar: Vec<StateVector>,
    u_bar: Vec<InputVector>,
    x_ref: Vec<StateVector>,
    u_ref: Vec<InputVector>,
    // Limits.
    steer_max_rad: f64,
    ax_min_m_s2: f64,
    ax_max_m_s2: f64,
    power_w_per_kg: Option<f64>,
    vx_min_m_s: f64,
    /// Radius of the combined-acceleration bound (m/s^2), if any.
    friction_radius_m_s2: Option<f64>,
    edge_margin_m: f64,
    // Estimator.
    last_s_m: Option<f64>,
    s_unwrapped_m: f64,
    projector_jumps: usize,
    last_steer_rad: Option<f64>,
    // Statistics.
    qp_times_s: Vec<f64>,
    step_times_s: Vec<f64>,
    slack_active_steps: usize,
    failures: usize,
    failure_kinds: FailureCounts,
    max_slack_m: f64,
}

/// Why QPs failed, by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct FailureCounts {
    /// The time budget ran out.
    pub time_limit: usize,
    /// The iteration limit was reached.
    pub max_iterations: usize,
    /// Infeasible (hard bounds only) or numerical failure.
    pub numerical: usize,
    /// The QP data were invalid (a non-finite linearisation or reference).
    pub bad_data: usize,
}

impl MpcController {
    /// A controller tracking `plan` on `track` with the nominal model of `vehicle`, compensated
    /// by `gp` (an MPC-residual GP: outputs `mpc_dvy`, `mpc_dyaw_rate`, ...; features by the
    /// residual table's names) when given.
    pub fn new(
        track: &Track,
        vehicle: &VehicleParams,
        plan: &Plan,
        gp: Option<GpModel>,
        config: &MpcConfig,
    ) -> Result<Self, MpcError> {
        config.validate()?;
        check_plan(track, plan)?;
        let n = config.horizon;
        let model = Model::new(vehicle);
        let lim = &vehicle.limits;
        let mut qp = MpcQp::new(n);
        qp.set_weights(config.weights);
        qp.set_ey_softening(config.ey_soft);
        let rate = config
            .steer_rate_max_rad_s
            .unwrap_or(lim.steer_rate_max_rad_s);
        qp.set_steer_step_max(rate * config.dt_s);
        let solver = QpSolver::new(n, config.qp.clone())?;
        let gp = gp.map(|m| Compensation::new(m, n)).transpose()?;
        let mut c = Self {
            track: track.clone(),
            plan: plan.clone(),
            model,
            config: config.clone(),
            gp,
            qp,
            solver,
            applied: QpSolution::new(n),
            have_solution: false,
            consecutive_failures: 0,
            x_bar: vec![StateVector::zeros(); n + 1],
            u_bar: vec![InputVector::zeros(); n],
            x_ref: vec![StateVector::zeros(); n + 1],
            u_ref: vec![InputVector::zeros(); n],
            steer_max_rad: lim.steer_max_rad,
            ax_min_m_s2: lim.ax_min_m_s2,
            ax_max_m_s2: lim.ax_max_m_s2,
            power_w_per_kg: vehicle
                .effects
                .power_limit
                .map(|p| p.p_max / vehicle.chassis.mass_kg),
            vx_min_m_s: lim.vx_min_m_s,
            friction_radius_m_s2: config.friction_circle.map(|f| {
                f * vehicle.tire.front.mu.min(vehicle.tire.rear.mu) * crate::vehicle::G_M_S2
            }),
            edge_margin_m: config
                .edge_margin_m
                .unwrap_or(0.5 * vehicle.chassis.chassis_width_m),
            last_s_m: None,
            s_unwrapped_m: 0.0,
            projector_jumps: 0,
            last_steer_rad: None,
            qp_times_s: Vec::new(),
            step_times_s: Vec::new(),
            slack_active_steps: 0,
            failures: 0,
            failure_kinds: FailureCounts::default(),
            max_slack_m: 0.0,
        };
        // 20 minutes at 20 Hz: a run of that length records without reallocating.
        c.reserve_steps(24_000);
        Ok(c)
    }

    /// Reserves the timing records for `steps` control steps (so `control` never allocates).
    pub fn reserve_steps(&mut self, steps: usize) {
        self.qp_times_s
            .reserve(steps.saturating_sub(self.qp_times_s.len()));
        self.step_times_s
            .reserve(steps.saturating_sub(self.step_times_s.len()));
    }

    /// The settings.
    pub fn config(&self) -> &MpcConfig {
        &self.config
    }

    /// QP statistics so far.
    pub fn stats(&self) -> QpStats {
        let (median, p99, max) = quantiles_ms(&self.qp_times_s);
        QpStats {
            median_ms: median,
            p99_ms: p99,
            max_ms: max,
            slack_active_steps: self.slack_active_steps,
            failures: self.failures,
        }
    }

    /// Wall-clock time of every whole control step so far (s): estimate, reference,
    /// linearisation, GP, QP.
    pub fn control_step_times_s(&self) -> &[f64] {
        &self.step_times_s
    }

    /// QP solve time of every step so far (s).
    pub fn qp_times_s(&self) -> &[f64] {
        &self.qp_times_s
    }

    /// Why the failed QPs failed.
    pub fn failure_counts(&self) -> FailureCounts {
        self.failure_kinds
    }

    /// Largest track slack of an applied solution so far (m).
    pub fn max_slack_m(&self) -> f64 {
        self.max_slack_m
    }

    /// Times the projector lost the car and searched the whole track.
    pub fn projector_jumps(&self) -> usize {
        self.projector_jumps
    }

    /// The QP of the last step (tests, cross-checks).
    pub fn last_qp(&self) -> &MpcQp {
        &self.qp
    }

    /// The nominal trajectory of the last step's linearisation (`x_bar_0..x_bar_N`).
    pub fn nominal_states(&self) -> &[StateVector] {
        &self.x_bar
    }

    /// The trajectory applied at the last step (solution, or the shifted previous one).
    pub fn applied_solution(&self) -> &QpSolution {
        &self.applied
    }

    /// Whether a GP compensation is used.
    pub fn has_gp(&self) -> bool {
        self.gp.is_some()
    }

    /// Frenet state estimate `[vx, vy, yaw_rate, e_psi, e_y, s]` from a measurement, with `s`
    /// unwrapped across the lap line; updates the estimator.
    fn estimate(&mut self, m: &Measurement) -> StateVector {
        let mut pr = self.track.projector();
        if let Some(s) = self.last_s_m {
            pr.seed(s);
        }
        let f = pr.project(m.x_m, m.y_m);
        self.projector_jumps += pr.jumps;
        match self.last_s_m {
            Some(s0) => self.s_unwrapped_m += self.track.ds_between(s0, f.s),
            None => self.s_unwrapped_m = f.s,
        }
        self.last_s_m = Some(f.s);
        StateVector::from([
            m.vx_m_s,
            m.vy_m_s,
            m.yaw_rate_rad_s,
            f.e_psi(m.psi_rad),
            f.e_y,
            self.s_unwrapped_m,
        ])
    }

    /// The state `delay_compensation_s` ahead: Euler steps of at most 10 ms of the nominal
    /// model under the command already sent.
    fn predict_delay(&self, x: &StateVector, steer: f64, accel: f64) -> StateVector {
        let tau = self.config.delay_compensation_s;
        if tau <= 0.0 {
            return *x;
        }
        let steps = (tau / 0.01).ceil().max(1.0);
        let h = tau / steps;
        let mut z: [f64; NX] = (*x).into();
        z[0] = z[0].max(self.vx_min_m_s);
        for _ in 0..steps as usize {
            z = self.model.step_euler(&self.track, &z, &[steer, accel], h);
            z[0] = z[0].max(self.vx_min_m_s);
        }
        StateVector::from(z)
    }

    /// Fills `x_ref` (1..=N) and `u_ref` (0..N-1) from the plan, anchored at the car's `s`.
    fn reference(&mut self, s_unwrapped: f64) {
        let s_here = self.track.wrap_s(s_unwrapped);
        let t0 = self.plan.at_s(s_here).t_s;
        let dt = self.config.dt_s;
        for k in 0..=self.config.horizon {
            let p = self.plan.at_time(t0 + k as f64 * dt);
            if k < self.config.horizon {
                self.u_ref[k] = InputVector::new(p.steer_rad, p.a_x_m_s2);
            }
            let mut ds = self.track.ds_between(s_here, p.s_m);
            if k > 0 && ds < self.x_ref[k - 1][5] - s_unwrapped - 1.0 {
                // More than half a lap ahead (very long horizons): keep the progress monotone.
                ds += self.track.length_m();
            }
            self.x_ref[k] = StateVector::from([
                p.vx_m_s,
                p.vy_m_s,
                p.yaw_rate_rad_s,
                p.e_psi_rad,
                p.e_y_m,
                s_unwrapped + ds,
            ]);
        }
    }

    /// Fills the nominal trajectory: the applied solution shifted one step, or the reference.
    fn nominal(&mut self, x0: &StateVector) {
        let n = self.config.horizon;
        if self.have_solution {
            for k in 1..=n {
                self.x_bar[k] = self.applied.x[(k + 1).min(n)];
            }
            for k in 0..n {
                self.u_bar[k] = self.applied.u[(k + 1).min(n - 1)];
            }
        } else {
            self.x_bar[1..=n].copy_from_slice(&self.x_ref[1..=n]);
            self.u_bar.copy_from_slice(&self.u_ref);
        }
        self.x_bar[0] = *x0;
        for x in &mut self.x_bar {
            // The model divides by vx: keep the linearisation point at driving speed.
            x[0] = x[0].max(self.vx_min_m_s);
        }
        if let Some(p) = self.power_w_per_kg {
            // The model caps a_x at p_max / (m vx): linearised above the cap, a_x would have no
            // effect at all (B's column zero) and the QP could pick any a_x. Linearise just
            // inside; the QP's own bound a_x <= p_max / (m vx_bar) keeps the cap.
            for (u, x) in self.u_bar.iter_mut().zip(&self.x_bar) {
                u[IDX_ACCEL] = u[IDX_ACCEL].min(p / x[0] * (1.0 - 1e-6));
            }
        }
    }

    /// GP offsets on the nominal trajectory, added to `D_k` of the QP.
    fn add_compensation(&mut self, steer_prev: f64, accel_prev: f64) {
        let Some(gp) = self.gp.as_mut() else {
            return;
        };
        let n = self.config.horizon;
        let dt = self.config.dt_s;
        let d = gp.features.len();
        for k in 0..n {
            let (x, u) = (&self.x_bar[k], &self.u_bar[k]);
            let u_prev = if k == 0 {
                InputVector::new(steer_prev, accel_prev)
            } else {
                self.u_bar[k - 1]
            };
            for (j, f) in gp.features.iter().enumerate() {
                gp.z[k * d + j] = match *f {
                    Feature::State(5) => self.track.wrap_s(x[5]),
                    Feature::State(i) => x[i],
                    Feature::Input(i) => u[i],
                    Feature::InputRate(i) => (u[i] - u_prev[i]) / dt,
                    Feature::Kappa => self.track.curvature(x[5]),
                };
            }
        }
        gp.model.predict_mean_into(&gp.z, &mut gp.mu);
        let o = gp.targets.len();
        for k in 0..n {
            let dyn_k = self.qp.dynamics_mut(k);
            for (j, &t) in gp.targets.iter().enumerate() {
                let v = gp.mu[k * o + j];
                // A non-finite prediction (feature out of the model's domain) adds nothing.
                if v.is_finite() {
                    dyn_k.d[t] += v;
                }
            }
        }
    }

    /// Writes dynamics, reference and bounds of this step into the QP.
    fn fill_qp(&mut self, x0: &StateVector, steer_prev: f64) {
        let n = self.config.horizon;
        let dt = self.config.dt_s;
        // The QP works in arc length relative to the car, `s - s_0`: absolute arc lengths of
        // thousands of metres next to states of order one would cost the interior point
        // accuracy. Shifting `s` by `c` changes the affine term by `(A - I) e_s c`.
        let c = x0[IDX_S];
        let mut x0_rel = *x0;
        x0_rel[IDX_S] = 0.0;
        self.qp.set_initial(&x0_rel, steer_prev);
        for k in 0..n {
            let xb: [f64; NX] = self.x_bar[k].into();
            let ub: [f64; NU] = self.u_bar[k].into();
            let lin = self.model.linearize_euler(&self.track, &xb, &ub, dt);
            let d = self.qp.dynamics_mut(k);
            *d.a = lin.a;
            *d.b = lin.b;
            *d.d = lin.d + lin.a.column(IDX_S) * c;
            d.d[IDX_S] -= c;
            let mut ax_max = self.ax_max_m_s2;
            if let Some(p) = self.power_w_per_kg {
                ax_max = ax_max.min(p / xb[0]);
            }
            let mut ax_min = self.ax_min_m_s2;
            if let Some(r) = self.friction_radius_m_s2 {
                let ay = xb[0] * xb[2];
                let room = (r * r - ay * ay).max(0.0).sqrt().max(MIN_AX_AUTHORITY_M_S2);
                ax_max = ax_max.min(room);
                ax_min = ax_min.max(-room);
            }
            let ax_max = ax_max.max(ax_min);
            self.qp.set_input_bounds(
                k,
                &InputVector::new(-self.steer_max_rad, ax_min),
                &InputVector::new(self.steer_max_rad, ax_max),
            );
            self.qp.set_input_reference(k, &self.u_ref[k]);
        }
        for k in 1..=n {
            let mut xr = self.x_ref[k];
            xr[IDX_S] -= c;
            self.qp.set_state_reference(k, &xr);
            let s = self.x_ref[k][5];
            let hi = self.track.width_left(s) - self.edge_margin_m;
            let lo = -(self.track.width_right(s) - self.edge_margin_m);
            // A track narrower than the car: aim for the centre line (bounds meet at 0).
            self.qp.set_ey_bounds(k, lo.min(0.0), hi.max(0.0));
        }
    }

    /// One control step without timing: returns the input to apply.
    fn step(&mut self, m: &Measurement) -> InputVector {
        let x_meas = self.estimate(m);
        let steer_prev = match self.last_steer_rad {
            Some(d) => d,
            None => {
                let t0 = self.plan.at_s(self.track.wrap_s(x_meas[IDX_S])).t_s;
                self.plan.at_time(t0).steer_rad
            }
        };
        let accel_prev = if self.have_solution {
            self.applied.u[0][IDX_ACCEL]
        } else {
            let t0 = self.plan.at_s(self.track.wrap_s(x_meas[IDX_S])).t_s;
            self.plan.at_time(t0).a_x_m_s2
        };
        let x0 = self.predict_delay(&x_meas, steer_prev, accel_prev);
        self.reference(x0[5]);
        self.nominal(&x0);
        self.fill_qp(&x0, steer_prev);
        self.add_compensation(steer_prev, accel_prev);
        let n = self.config.horizon;
        let solved = match self.solver.solve(&self.qp) {
            Ok(sol) => {
                self.qp_times_s.push(sol.solve_time_s);
                let finite = sol.u.iter().all(|u| u.iter().all(|v| v.is_finite()));
                let kinds = &mut self.failure_kinds;
                match sol.status {
                    QpStatus::Solved if finite => true,
                    QpStatus::Solved => {
                        kinds.numerical += 1;
                        false
                    }
                    QpStatus::TimeLimit => {
                        kinds.time_limit += 1;
                        false
                    }
                    QpStatus::MaxIterations => {
                        kinds.max_iterations += 1;
                        false
                    }
                    _ => {
                        kinds.numerical += 1;
                        false
                    }
                }
            }
            Err(_) => {
                self.qp_times_s.push(0.0);
                self.failure_kinds.bad_data += 1;
                false
            }
        };
        if solved {
            self.applied.copy_from(self.solver.solution());
            for x in &mut self.applied.x {
                x[IDX_S] += x0[IDX_S];
            }
            self.have_solution = true;
            self.consecutive_failures = 0;
        } else {
            self.failures += 1;
            self.consecutive_failures += 1;
            if self.have_solution && self.consecutive_failures < n {
                self.applied.shift_in_place();
            } else {
                // Nothing left to shift: follow the plan's inputs open loop.
                self.have_solution = false;
                self.applied.u.copy_from_slice(&self.u_ref);
                self.applied.x[0] = x0;
                self.applied.x[1..].copy_from_slice(&self.x_ref[1..]);
                self.applied.slack_active = false;
                self.applied.max_ey_slack_m = 0.0;
            }
        }
        if self.applied.slack_active {
            self.slack_active_steps += 1;
        }
        self.max_slack_m = self.max_slack_m.max(self.applied.max_ey_slack_m);
        let mut u = self.applied.u[0];
        u[IDX_STEER] = u[IDX_STEER].clamp(-self.steer_max_rad, self.steer_max_rad);
        self.last_steer_rad = Some(u[IDX_STEER]);
        u
    }
}

impl Controller for MpcController {
    fn control(&mut self, _t_s: f64, measurement: &Measurement) -> Command {
        let start = Instant::now();
        let u = self.step(measurement);
        self.step_times_s.push(start.elapsed().as_secs_f64());
        Command {
            steer_rad: u[IDX_STEER],
            accel_m_s2: u[IDX_ACCEL],
        }
    }
}

/// Checks that `plan` belongs to `track` and can be interpolated.
fn check_plan(track: &Track, plan: &Plan) -> Result<(), MpcError> {
    if plan.len() < 4 {
        return Err(MpcError::Plan {
            message: format!(
                "{} stages; a plan needs at least 4 (make one with `pitwall plan`)",
                plan.len()
            ),
        });
    }
    let (lp, lt) = (plan.summary.track_length_m, track.length_m());
    if (lp - lt).abs() > 1e-3 * lt {
        return Err(MpcError::Plan {
            message: format!(
                "made for a track of length {lp:.1} m (`{}`), but this track `{}` is {lt:.1} m long: pass the plan's track with --track, or plan again on this one",
                plan.summary.track,
                track.name()
            ),
        });
    }
    // Same length is not the same track: a reversed copy (or another layout of that length)
    // puts the plan's points elsewhere.
    let (worst_m, worst_s) = plan.distance_from_track(track);
    if !(worst_m <= crate::plan::PLAN_ON_TRACK_TOL_M) {
        return Err(MpcError::Plan {
            message: format!(
                "made on `{}`, whose line is not this track `{}`: at s = {worst_s:.0} m the plan's point is {worst_m:.1} m from where its e_y puts it on this track (a plan made on the reversed track, or on another layout of the same length?): pass the plan's track with --track, or plan again on this one",
                plan.summary.track,
                track.name()
            ),
        });
    }
    let t = plan.lap_time_s();
    if !(t.is_finite() && t > 0.0) || plan.vx_m_s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(MpcError::Plan {
            message: format!(
                "lap time {t} s or a speed is not positive and finite: the plan is broken; plan again"
            ),
        });
    }
    Ok(())
}

/// Median, 99th percentile (nearest rank) and maximum of `times_s`, in milliseconds (NaN when
/// empty).
pub(crate) fn quantiles_ms(times_s: &[f64]) -> (f64, f64, f64) {
    if times_s.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v: Vec<f64> = times_s.iter().map(|t| t * 1e3).collect();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    let rank = ((0.99 * n as f64).ceil() as usize).clamp(1, n);
    (median, v[rank - 1], v[n - 1])
}
