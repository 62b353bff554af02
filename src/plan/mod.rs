//! Offline trajectory planning (the paper's Section IV-A/B): curvature-optimal and
//! time-optimal plans on a closed track, optionally with a GP compensation of the planning
//! model.
//!
//! Input: a [`Track`], a [`VehicleParams`] file, a [`PlanConfig`] and, for the time-optimal
//! plan, a start (the curvature-optimal plan or a previous plan) and a [`PlanCompensation`].
//! Output: a [`Plan`]: one row per stage `s_k = k h` with the state, the inputs, time and the
//! geometry, plus a [`PlanSummary`] (lap time, solver status, residuals). [`io`] writes and
//! reads it as Parquet (schema `pitwall.plan`); [`Plan::at_s`] and [`Plan::at_time`] interpolate
//! it for a tracking controller.
//!
//! ## Curvature-optimal plan
//! [`curvature::min_curvature_path`] minimises `sum_k kappa_k^2` of the path `c(s) + e_y(s) n(s)`
//! within the corridor (Gauss–Newton on the Menger curvature, one Clarabel QP per step), then
//! [`speed_profile`] gives the friction-limited speed of that path with the nominal model's
//! steady-state cornering limit, the drive/power and braking limits and the combined-acceleration
//! circle. Each stage is completed to a full state by the model's steady state at that speed
//! (sideslip, yaw rate, steer); this is the warm start of the time-optimal NLP.
//!
//! ## Time-optimal plan
//! [`problem::TimeProblem`] is the paper's eq. (9) in the spatial domain with trapezoidal
//! defects (see there for why not explicit Euler), periodic, with the track corridor, steering,
//! acceleration and power limits and the friction circle. [`sqp`] solves it.
//!
//! **Why an SQP on Clarabel.** The problem has ~7 N = 6000 variables on Tokyo but only
//! stage-local coupling, so its KKT matrices are banded (plus the periodic wrap). A
//! sequential-QP method sees exactly that structure: each subproblem is one sparse convex QP,
//! which Clarabel (pure Rust, sparse LDL, the project's QP solver) solves in tens of
//! milliseconds, and the exact Lagrangian Hessian comes from num-dual stage by stage. Interior
//! point NLP solvers (IPOPT) need a C/Fortran library that the default build must not require;
//! OpEn/PANOC (pure Rust) handles general constraints only through an augmented Lagrangian and
//! needs many more function evaluations on a problem this stiff and this ill-conditioned. The
//! trust-region Sl1QP variant (elastic constraints, l1 merit) is chosen for robustness: its
//! QPs are feasible from any start, so infeasible warm starts (a new GP compensation, a plan of
//! another model) are handled without a separate restoration phase.
//!
//! **Guarantees** (see [`sqp`]): limit points are KKT points of the NLP or stationary points of
//! the constraint violation; locally the convergence is fast where the Hessian blocks need no
//! convexification, linear elsewhere. A solve that stops early (iteration limit, stalled trust
//! region) returns the best point found with its status, its constraint violation and its KKT
//! residual, never silently; one stopped by `--steps` returns the point those steps reached,
//! flagged `step_limit` with its violation.
//!
//! ## Compensation
//! With a [`PlanCompensation`] the dynamics are `f + mu(z(x_hat_k, u_hat_k))`, `mu` evaluated
//! once on the start trajectory `(x_hat, u_hat)` and held constant in the NLP (the paper's
//! constant-compensation trick, eq. 10).

pub mod compensation;
pub mod curvature;
mod error;
pub mod grid;
pub mod io;
pub mod limits;
pub mod problem;
pub mod speed_profile;
pub mod sqp;

use serde::{Deserialize, Serialize};

pub use compensation::{PlanCompensation, StagePoint, ZeroCompensation};
pub use error::PlanError;
pub use sqp::{IterationLog, SolveStatus, SqpSettings};

use crate::track::Track;
use crate::vehicle::VehicleParams;
use curvature::CurvatureConfig;
use grid::{Grid, wrap_angle};
use limits::PlanVehicle;
use problem::{NU, NX, TimeProblem};

/// Reads a number that JSON stored as `null` because it was NaN (serde_json writes NaN as
/// null and refuses null for an `f64`).
pub(crate) fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Which plan to make.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PlanMode {
    /// Minimum summed squared curvature path with a friction-limited speed profile.
    Curvature,
    /// Minimum lap time (the paper's eq. 9).
    Time,
}

/// Settings of planning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanConfig {
    /// Target stage spacing (m); the grid uses `h = L / round(L / ds)`.
    pub ds_m: f64,
    /// Safety margin beyond the chassis half-width on each side (m).
    pub margin_m: f64,
    /// Combined-acceleration circle radius as a fraction of `min(mu) g`; `None` turns it off.
    pub friction_circle: Option<f64>,
    /// Weights of the input-rate regularisation `[steer, a_x]` (s per scaled unit squared;
    /// scaled units 0.1 rad and 5 m/s^2).
    pub rate_weight: [f64; 2],
    /// Slip-angle limit as a fraction of each tyre's peak slip; `None` turns it off.
    pub slip_limit: Option<f64>,
    /// Minimum-curvature QP settings.
    pub curvature: CurvatureConfig,
    /// SQP settings.
    pub sqp: SqpSettings,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            ds_m: 5.0,
            margin_m: 0.2,
            friction_circle: Some(1.0),
            rate_weight: [1e-3, 1e-5],
            slip_limit: Some(1.0),
            curvature: CurvatureConfig::default(),
            sqp: SqpSettings::default(),
        }
    }
}

impl PlanConfig {
    /// Checks the settings; the error names the setting.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |field: &'static str, value: f64, need: &str| {
            Err(PlanError::BadConfig {
                field,
                value,
                need: need.into(),
            })
        };
        if !(self.ds_m.is_finite() && self.ds_m >= 0.5 && self.ds_m <= 50.0) {
            return bad("ds", self.ds_m, "a grid spacing in metres, 0.5..50");
        }
        if !(self.margin_m.is_finite() && self.margin_m >= 0.0) {
            return bad("margin-m", self.margin_m, "a margin in metres >= 0");
        }
        if let Some(k) = self.friction_circle
            && !(k.is_finite() && k > 0.0 && k <= 2.0)
        {
            return bad("friction-circle", k, "a fraction of mu g in (0, 2]");
        }
        if let Some(k) = self.slip_limit
            && !(k.is_finite() && k > 0.0 && k <= 1.5)
        {
            return bad("slip-limit", k, "a fraction of the peak slip in (0, 1.5]");
        }
        for w in self.rate_weight {
            if !(w.is_finite() && w >= 0.0) {
                return bad("rate-weight", w, "a weight >= 0");
            }
        }
        let s = &self.sqp;
        if s.max_iterations == 0 {
            return bad("max-iter", 0.0, "at least 1");
        }
        for (field, v) in [
            ("tol-feasibility", s.tol_feasibility),
            ("tol-stationarity", s.tol_stationarity),
            ("tol-complementarity", s.tol_complementarity),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v, "a positive tolerance");
            }
        }
        Ok(())
    }
}

/// What a plan file records about how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanSummary {
    /// Curvature- or time-optimal.
    pub mode: PlanMode,
    /// Track name.
    pub track: String,
    /// Track length (m).
    pub track_length_m: f64,
    /// Number of stages.
    pub stages: usize,
    /// Stage spacing (m).
    pub ds_m: f64,
    /// Planned lap time (s).
    pub lap_time_s: f64,
    /// Solver status (`not_solved` for curvature plans).
    pub status: SolveStatus,
    /// Whether the NLP converged (curvature plans: whether the QP iteration did).
    pub converged: bool,
    /// SQP iterations (curvature plans: Gauss–Newton QPs).
    pub iterations: usize,
    /// Largest violation of the dynamics and inequality constraints (scaled units; 0 for
    /// curvature plans, whose dynamics are not constrained).
    pub max_constraint_violation: f64,
    /// KKT residual `max(stationarity, complementarity)` (NaN when not evaluated; JSON null).
    #[serde(deserialize_with = "f64_or_nan")]
    pub optimality_residual: f64,
    /// Wall time of the solve (s).
    pub solve_seconds: f64,
    /// Seconds inside Clarabel.
    pub qp_seconds: f64,
    /// Lap time of the start trajectory (s), for time-optimal plans.
    pub start_lap_time_s: Option<f64>,
    /// Largest constraint violation of the start trajectory (after clamping it to the
    /// variable bounds), for time-optimal plans: how far an infeasible warm start was from
    /// the model it is solved with.
    #[serde(default)]
    pub start_violation: Option<f64>,
    /// For a drivable curvature plan ([`plan_curvature_drivable`]): the half-width (m) of the
    /// corridor its line was held in while the NLP re-timed it.
    #[serde(default)]
    pub pinned_path_m: Option<f64>,
    /// The compensation used (`none` for the nominal model).
    pub compensation: String,
    /// Largest `|d steer / dt|` of the plan (rad/s), against `limits.steer_rate_max_rad_s`
    /// (not a constraint of the NLP; reported so that a controller knows).
    pub max_steer_rate_rad_s: f64,
    /// Largest `sqrt(a_x^2 + (vx yaw_rate)^2)` (m/s^2).
    pub max_combined_accel_m_s2: f64,
}

/// A plan: one row per stage.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// How it was made.
    pub summary: PlanSummary,
    /// Arc length (m).
    pub s_m: Vec<f64>,
    /// Position x (m).
    pub x_m: Vec<f64>,
    /// Position y (m).
    pub y_m: Vec<f64>,
    /// Yaw (rad, in `[-pi, pi)`).
    pub psi_rad: Vec<f64>,
    /// Lateral offset (m, left positive).
    pub e_y_m: Vec<f64>,
    /// Heading error (rad).
    pub e_psi_rad: Vec<f64>,
    /// Longitudinal speed (m/s).
    pub vx_m_s: Vec<f64>,
    /// Lateral speed (m/s).
    pub vy_m_s: Vec<f64>,
    /// Yaw rate (rad/s).
    pub yaw_rate_rad_s: Vec<f64>,
    /// Road-wheel angle (rad).
    pub steer_rad: Vec<f64>,
    /// Longitudinal input (m/s^2).
    pub a_x_m_s2: Vec<f64>,
    /// Time since `s = 0` (s).
    pub t_s: Vec<f64>,
    /// Centre-line curvature (1/m).
    pub kappa_1_m: Vec<f64>,
    /// Time from this stage to the next (s).
    pub dt_s: Vec<f64>,
    /// Compensation of `vy'` used (m/s^2).
    pub mu_dvy_m_s2: Vec<f64>,
    /// Compensation of `yaw_rate'` used (rad/s^2).
    pub mu_dyaw_rate_rad_s2: Vec<f64>,
    /// The solver's iteration log (empty for curvature plans).
    pub log: Vec<IterationLog>,
}

/// One interpolated point of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanPoint {
    /// Arc length (m, in `[0, L)`).
    pub s_m: f64,
    /// Position x (m).
    pub x_m: f64,
    /// Position y (m).
    pub y_m: f64,
    /// Yaw (rad).
    pub psi_rad: f64,
    /// Lateral offset (m).
    pub e_y_m: f64,
    /// Heading error (rad).
    pub e_psi_rad: f64,
    /// Longitudinal speed (m/s).
    pub vx_m_s: f64,
    /// Lateral speed (m/s).
    pub vy_m_s: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate_rad_s: f64,
    /// Road-wheel angle (rad).
    pub steer_rad: f64,
    /// Longitudinal input (m/s^2).
    pub a_x_m_s2: f64,
    /// Time since `s = 0` (s, in `[0, T)`).
    pub t_s: f64,
    /// Centre-line curvature (1/m).
    pub kappa_1_m: f64,
}

/// Largest distance (m) between a plan's point and the point its `s` and `e_y` give on a
/// track for the plan to belong to that track. Loading the same CSV gives the same spline
/// (mm); a different layout of the same length is off by metres at least somewhere.
pub const PLAN_ON_TRACK_TOL_M: f64 = 0.5;

impl Plan {
    /// The largest distance (m) between the plan's points and where its `s` and `e_y` put
    /// them on `track`, and the `s` (m) where it is. A plan's points are the centre line
    /// plus `e_y` along the normal, so on its own track this is the spline's rounding; a
    /// reversed copy, or another layout of the same length, puts them metres away. NaN if a
    /// point is not finite.
    pub fn distance_from_track(&self, track: &Track) -> (f64, f64) {
        let (mut worst_m, mut worst_s) = (0.0f64, 0.0);
        for k in 0..self.len() {
            let s = self.s_m[k];
            let [cx, cy] = track.point(s);
            let [tx, ty] = track.tangent(s);
            let e = self.e_y_m[k];
            let gap = (cx - ty * e - self.x_m[k]).hypot(cy + tx * e - self.y_m[k]);
            if !(gap <= worst_m) {
                (worst_m, worst_s) = (gap, s);
                if gap.is_nan() {
                    break;
                }
            }
        }
        (worst_m, worst_s)
    }

    /// Number of stages.
    pub fn len(&self) -> usize {
        self.s_m.len()
    }

    /// True when the plan has no stages.
    pub fn is_empty(&self) -> bool {
        self.s_m.is_empty()
    }

    /// Planned lap time (s).
    pub fn lap_time_s(&self) -> f64 {
        self.summary.lap_time_s
    }

    /// Reads a plan file (see [`io::read`]).
    pub fn load(path: &std::path::Path) -> Result<Self, PlanError> {
        Ok(io::read(path)?.1)
    }

    /// The state at stage `k`: `[vx, vy, yaw_rate, e_psi, e_y]`.
    pub fn state(&self, k: usize) -> [f64; NX] {
        [
            self.vx_m_s[k],
            self.vy_m_s[k],
            self.yaw_rate_rad_s[k],
            self.e_psi_rad[k],
            self.e_y_m[k],
        ]
    }

    /// The inputs at stage `k`: `[steer, a_x]`.
    pub fn input(&self, k: usize) -> [f64; NU] {
        [self.steer_rad[k], self.a_x_m_s2[k]]
    }

    /// Stage points for a compensation model.
    pub fn stage_points(&self) -> Vec<StagePoint> {
        (0..self.len())
            .map(|k| StagePoint {
                s_m: self.s_m[k],
                x: self.state(k),
                u: self.input(k),
            })
            .collect()
    }

    /// Linear interpolation between stages `k` and `k + 1` (periodic) at fraction `a`.
    fn blend(&self, k: usize, a: f64) -> PlanPoint {
        let n = self.len();
        let k1 = (k + 1) % n;
        let (l, t_lap) = (self.summary.track_length_m, self.summary.lap_time_s);
        let lin = |v: &[f64]| v[k] + a * (v[k1] - v[k]);
        let s1 = if k1 == 0 { l } else { self.s_m[k1] };
        let t1 = if k1 == 0 { t_lap } else { self.t_s[k1] };
        let s = self.s_m[k] + a * (s1 - self.s_m[k]);
        let t = self.t_s[k] + a * (t1 - self.t_s[k]);
        let dpsi = wrap_angle(self.psi_rad[k1] - self.psi_rad[k]);
        PlanPoint {
            s_m: if s >= l { s - l } else { s },
            x_m: lin(&self.x_m),
            y_m: lin(&self.y_m),
            psi_rad: wrap_angle(self.psi_rad[k] + a * dpsi),
            e_y_m: lin(&self.e_y_m),
            e_psi_rad: lin(&self.e_psi_rad),
            vx_m_s: lin(&self.vx_m_s),
            vy_m_s: lin(&self.vy_m_s),
            yaw_rate_rad_s: lin(&self.yaw_rate_rad_s),
            steer_rad: lin(&self.steer_rad),
            a_x_m_s2: lin(&self.a_x_m_s2),
            t_s: if t >= t_lap { t - t_lap } else { t },
            kappa_1_m: lin(&self.kappa_1_m),
        }
    }

    /// The plan at arc length `s` (any real; wrapped to the lap), linear between stages.
    pub fn at_s(&self, s_m: f64) -> PlanPoint {
        let l = self.summary.track_length_m;
        let s = s_m.rem_euclid(l);
        let k = self.s_m.partition_point(|&v| v <= s).saturating_sub(1);
        let k1 = (k + 1) % self.len();
        let s1 = if k1 == 0 { l } else { self.s_m[k1] };
        let a = ((s - self.s_m[k]) / (s1 - self.s_m[k])).clamp(0.0, 1.0);
        self.blend(k, a)
    }

    /// The plan at time `t` since the start of the lap (any real; wrapped), linear between
    /// stages.
    pub fn at_time(&self, t_s: f64) -> PlanPoint {
        let t_lap = self.summary.lap_time_s;
        let t = t_s.rem_euclid(t_lap);
        let k = self.t_s.partition_point(|&v| v <= t).saturating_sub(1);
        let k1 = (k + 1) % self.len();
        let t1 = if k1 == 0 { t_lap } else { self.t_s[k1] };
        let a = ((t - self.t_s[k]) / (t1 - self.t_s[k])).clamp(0.0, 1.0);
        self.blend(k, a)
    }
}

/// Builds the plan table from stage values; `tau[k] = 1/s'_k` (s/m).
#[allow(clippy::too_many_arguments)]
fn assemble(
    grid: &Grid,
    pv: &PlanVehicle,
    x: &[[f64; NX]],
    u: &[[f64; NU]],
    tau: &[f64],
    comp: &[[f64; 2]],
    summary: PlanSummary,
    log: Vec<IterationLog>,
) -> Plan {
    let n = grid.n();
    let h = grid.h_m;
    let dt: Vec<f64> = (0..n)
        .map(|k| 0.5 * h * (tau[k] + tau[(k + 1) % n]))
        .collect();
    let mut t = Vec::with_capacity(n);
    let mut acc = 0.0;
    for &d in &dt {
        t.push(acc);
        acc += d;
    }
    let col = |i: usize| x.iter().map(|s| s[i]).collect::<Vec<f64>>();
    let pts: Vec<[f64; 2]> = (0..n).map(|k| grid.point(k, x[k][4])).collect();
    let max_rate = (0..n)
        .map(|k| (u[(k + 1) % n][0] - u[k][0]).abs() / dt[k])
        .fold(0.0f64, f64::max);
    let max_acc = (0..n)
        .map(|k| u[k][1].hypot(x[k][0] * x[k][2]))
        .fold(0.0f64, f64::max);
    let _ = pv;
    let mut summary = summary;
    summary.lap_time_s = acc;
    summary.max_steer_rate_rad_s = max_rate;
    summary.max_combined_accel_m_s2 = max_acc;
    Plan {
        summary,
        s_m: grid.s_m.clone(),
        x_m: pts.iter().map(|p| p[0]).collect(),
        y_m: pts.iter().map(|p| p[1]).collect(),
        psi_rad: (0..n)
            .map(|k| wrap_angle(grid.heading_rad[k] + x[k][3]))
            .collect(),
        e_y_m: col(4),
        e_psi_rad: col(3),
        vx_m_s: col(0),
        vy_m_s: col(1),
        yaw_rate_rad_s: col(2),
        steer_rad: u.iter().map(|v| v[0]).collect(),
        a_x_m_s2: u.iter().map(|v| v[1]).collect(),
        t_s: t,
        kappa_1_m: grid.kappa.clone(),
        dt_s: dt,
        mu_dvy_m_s2: comp.iter().map(|c| c[0]).collect(),
        mu_dyaw_rate_rad_s2: comp.iter().map(|c| c[1]).collect(),
        log,
    }
}

/// `1/s'` of a stage from its state (s/m).
fn tau_of(kappa: f64, x: &[f64; NX]) -> f64 {
    let [vx, vy, _, epsi, ey] = *x;
    (1.0 - kappa * ey) / (vx * epsi.cos() - vy * epsi.sin())
}

/// The grid and planning vehicle of a track, vehicle and settings.
pub fn setup(
    track: &Track,
    vehicle: &VehicleParams,
    config: &PlanConfig,
) -> Result<(Grid, PlanVehicle), PlanError> {
    config.validate()?;
    let pv = PlanVehicle::new(vehicle, config.friction_circle);
    let grid = Grid::new(track, config.ds_m, pv.chassis_width_m, config.margin_m)?;
    Ok((grid, pv))
}

/// The curvature-optimal plan (path QP, then the speed profile and steady states).
pub fn plan_curvature(
    track: &Track,
    vehicle: &VehicleParams,
    config: &PlanConfig,
) -> Result<Plan, PlanError> {
    let (grid, pv) = setup(track, vehicle, config)?;
    curvature_on_grid(&grid, &pv, config)
}

fn curvature_on_grid(
    grid: &Grid,
    pv: &PlanVehicle,
    config: &PlanConfig,
) -> Result<Plan, PlanError> {
    let start = std::time::Instant::now();
    let n = grid.n();
    let path = curvature::min_curvature_path(grid, &config.curvature)?;
    let v_top = pv.top_speed_m_s();
    let mut limit = Vec::with_capacity(n);
    for k in 0..n {
        let ss = speed_profile::max_steady_speed(pv, path.kappa_1_m[k], grid.grade_rad[k], v_top)
            .ok_or(PlanError::NoSteadyState {
            s_m: grid.s_m[k],
            kappa_1_m: path.kappa_1_m[k],
            vx_min_m_s: pv.vx_min_m_s,
        })?;
        limit.push(ss);
    }
    let v_lim: Vec<f64> = limit.iter().map(|s| s.vx).collect();
    let v = speed_profile::speed_profile(pv, &v_lim, &path.kappa_1_m, &path.seg_m, &grid.grade_rad);
    let mut x = Vec::with_capacity(n);
    let mut u = Vec::with_capacity(n);
    for k in 0..n {
        let ss = speed_profile::steady_state(
            pv,
            path.kappa_1_m[k],
            grid.grade_rad[k],
            v[k],
            Some(&limit[k]),
        )
        .or_else(|| {
            speed_profile::steady_state(pv, path.kappa_1_m[k], grid.grade_rad[k], v[k], None)
        })
        .unwrap_or(speed_profile::SteadyState {
            vx: v[k],
            ..limit[k]
        });
        let k1 = (k + 1) % n;
        // Command: hold the speed in the corner plus the change to the next stage.
        let dv = (v[k1] * v[k1] - v[k] * v[k]) / (2.0 * path.seg_m[k]);
        let ax = (ss.a_x + dv).clamp(pv.ax_min_m_s2, pv.ax_drive_max(v[k]));
        // The body points along the path minus the sideslip.
        let beta = ss.vy.atan2(ss.vx);
        let epsi = path.heading_error_rad[k] - beta;
        x.push([ss.vx, ss.vy, ss.yaw_rate, epsi, path.e_y_m[k]]);
        u.push([ss.steer, ax]);
    }
    let tau: Vec<f64> = (0..n).map(|k| tau_of(grid.kappa[k], &x[k])).collect();
    let summary = PlanSummary {
        mode: PlanMode::Curvature,
        track: grid.track_name.clone(),
        track_length_m: grid.length_m,
        stages: n,
        ds_m: grid.h_m,
        lap_time_s: 0.0,
        status: SolveStatus::NotSolved,
        converged: path.last_step_m <= config.curvature.tol_step_m,
        iterations: path.iterations,
        max_constraint_violation: 0.0,
        optimality_residual: f64::NAN,
        solve_seconds: start.elapsed().as_secs_f64(),
        qp_seconds: 0.0,
        start_lap_time_s: None,
        start_violation: None,
        pinned_path_m: None,
        compensation: "none".into(),
        max_steer_rate_rad_s: 0.0,
        max_combined_accel_m_s2: 0.0,
    };
    let comp = vec![[0.0; 2]; n];
    Ok(assemble(grid, pv, &x, &u, &tau, &comp, summary, Vec::new()))
}

/// Where the time-optimal solve starts.
#[derive(Debug, Clone, Copy)]
pub enum Start<'a> {
    /// From the curvature-optimal plan on the same grid.
    Curvature,
    /// From a previous plan (interpolated by `s` onto the grid).
    Warm(&'a Plan),
}

/// The time-optimal plan. `max_steps` bounds the SQP iterations (the paper's single update
/// step per iteration); `observer` sees each iteration.
pub fn plan_time(
    track: &Track,
    vehicle: &VehicleParams,
    config: &PlanConfig,
    start: Start<'_>,
    compensation: &dyn PlanCompensation,
    max_steps: Option<usize>,
    observer: &mut dyn FnMut(&IterationLog),
) -> Result<Plan, PlanError> {
    solve_time(
        track,
        vehicle,
        config,
        start,
        compensation,
        max_steps,
        None,
        observer,
    )
}

/// Half-width (m) of the corridor [`plan_curvature_drivable`] leaves around the line.
pub const PIN_PATH_M: f64 = 0.01;

/// The curvature-optimal line re-timed under the planning model's dynamics: the time-optimal
/// NLP started from [`plan_curvature`] with `e_y` pinned to within [`PIN_PATH_M`] of its line.
///
/// Why: the curvature plan's quasi-steady speed profile assumes the car is in steady
/// cornering at every point; the model's yaw and lateral dynamics need distance to build up
/// slip, so that profile violates the dynamics (on Tokyo by 0.65 scaled units) and its lap
/// time is not one the model can drive. This plan's lap time is, so it is the figure the
/// time-optimal lap (which may also move the line) is compared with. The quasi-steady lap
/// time is kept as `start_lap_time_s`.
pub fn plan_curvature_drivable(
    track: &Track,
    vehicle: &VehicleParams,
    config: &PlanConfig,
    observer: &mut dyn FnMut(&IterationLog),
) -> Result<Plan, PlanError> {
    let mut p = solve_time(
        track,
        vehicle,
        config,
        Start::Curvature,
        &ZeroCompensation,
        None,
        Some(PIN_PATH_M),
        observer,
    )?;
    p.summary.mode = PlanMode::Curvature;
    Ok(p)
}

#[allow(clippy::too_many_arguments)]
fn solve_time(
    track: &Track,
    vehicle: &VehicleParams,
    config: &PlanConfig,
    start: Start<'_>,
    compensation: &dyn PlanCompensation,
    max_steps: Option<usize>,
    pin_m: Option<f64>,
    observer: &mut dyn FnMut(&IterationLog),
) -> Result<Plan, PlanError> {
    let t0 = std::time::Instant::now();
    let (grid, pv) = setup(track, vehicle, config)?;
    let n = grid.n();
    let first = match start {
        Start::Curvature => curvature_on_grid(&grid, &pv, config)?,
        Start::Warm(p) => {
            let l = grid.length_m;
            // 1e-3 relative: the same track read twice gives the same length to round-off;
            // another track differs by metres.
            if (p.summary.track_length_m - l).abs() > 1e-3 * l {
                return Err(PlanError::WarmTrackMismatch {
                    path: std::path::PathBuf::from(&p.summary.track),
                    plan_length_m: p.summary.track_length_m,
                    track_length_m: l,
                });
            }
            let (gap_m, at_s_m) = p.distance_from_track(track);
            if !(gap_m <= PLAN_ON_TRACK_TOL_M) {
                return Err(PlanError::WarmOtherLayout {
                    path: std::path::PathBuf::from(&p.summary.track),
                    gap_m,
                    at_s_m,
                });
            }
            p.clone()
        }
    };
    // Start values on this grid.
    let mut xs = Vec::with_capacity(n);
    let mut us = Vec::with_capacity(n);
    for k in 0..n {
        let q = first.at_s(grid.s_m[k]);
        xs.push([q.vx_m_s, q.vy_m_s, q.yaw_rate_rad_s, q.e_psi_rad, q.e_y_m]);
        us.push([q.steer_rad, q.a_x_m_s2]);
    }
    let stages: Vec<StagePoint> = (0..n)
        .map(|k| StagePoint {
            s_m: grid.s_m[k],
            x: xs[k],
            u: us[k],
        })
        .collect();
    let comp = compensation.offsets(&stages)?;
    let mut grid = grid;
    if let Some(w) = pin_m {
        // Only the timing of the start's line is free: a corridor of +-w around it (inside
        // the track's own corridor, which the start already respects).
        for (k, x) in xs.iter().enumerate() {
            let lo = (x[4] - w).max(grid.ey_lo_m[k]);
            let hi = (x[4] + w).min(grid.ey_hi_m[k]);
            grid.ey_lo_m[k] = lo.min(hi);
            grid.ey_hi_m[k] = hi.max(lo);
        }
    }
    let start_tau: Vec<f64> = (0..n).map(|k| tau_of(grid.kappa[k], &xs[k])).collect();
    let start_lap = grid.h_m * start_tau.iter().sum::<f64>();
    let problem = TimeProblem::new(
        &pv,
        &grid,
        comp.clone(),
        config.rate_weight,
        config.slip_limit,
    );
    let w0 = problem.pack(&xs, &us);
    let start_violation = {
        use sqp::Nlp;
        let clamped: Vec<f64> = w0
            .iter()
            .zip(problem.lower().iter().zip(problem.upper()))
            .map(|(v, (l, u))| v.clamp(*l, *u))
            .collect();
        sqp::violation(&problem.values(&clamped))
    };
    let r = sqp::solve(&problem, &w0, &config.sqp, max_steps, observer)?;
    let (x, u) = problem.unpack(&r.w);
    let (tau, _) = problem.stage_times(&r.w);
    let summary = PlanSummary {
        mode: PlanMode::Time,
        track: grid.track_name.clone(),
        track_length_m: grid.length_m,
        stages: n,
        ds_m: grid.h_m,
        lap_time_s: 0.0,
        status: r.status,
        converged: r.status.converged(),
        iterations: r.iterations,
        max_constraint_violation: r.violation,
        optimality_residual: r.stationarity.max(r.complementarity),
        solve_seconds: t0.elapsed().as_secs_f64(),
        qp_seconds: r.qp_seconds,
        start_lap_time_s: Some(start_lap),
        start_violation: Some(start_violation),
        pinned_path_m: pin_m,
        compensation: compensation.name(),
        max_steer_rate_rad_s: 0.0,
        max_combined_accel_m_s2: 0.0,
    };
    Ok(assemble(&grid, &pv, &x, &u, &tau, &comp, summary, r.log))
}

#[cfg(test)]
mod tests;
