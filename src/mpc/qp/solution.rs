//! The solver's output: status, trajectories, multipliers and diagnostics.

use super::problem::{IDX_STEER, InputVector, StateVector};

/// How a solve ended. Only `Solved` carries an optimal trajectory; on any other status the
/// controller falls back to the shifted previous solution ([`QpSolution::shift_in_place`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum QpStatus {
    /// Converged to the tolerances (and polished if enabled and successful).
    Solved,
    /// The iteration limit was reached; the trajectory is the last iterate.
    MaxIterations,
    /// The time limit was reached; the trajectory is the last iterate.
    TimeLimit,
    /// The hard constraints admit no solution (certified by a phase-I solve).
    Infeasible,
    /// A factorisation failed or the iterates stopped moving.
    NumericalError,
}

impl QpStatus {
    /// True for `Solved`.
    pub fn is_solved(self) -> bool {
        self == QpStatus::Solved
    }
}

/// Solution of one MPC QP, in the problem's stage layout. Preallocated by the solver and
/// overwritten by every solve (also a failed one, with its last iterate): a controller keeps
/// its plan in its own `QpSolution` ([`QpSolution::copy_from`] after a success,
/// [`QpSolution::shift_in_place`] after a failure).
#[derive(Debug, Clone)]
pub struct QpSolution {
    /// How the solve ended.
    pub status: QpStatus,
    /// States `x_0..x_N`.
    pub x: Vec<StateVector>,
    /// Inputs `u_0..u_{N-1}`; the controller applies `u[0]`.
    pub u: Vec<InputVector>,
    /// Track slacks `(below w_r, above w_l)` per stage `0..=N` in metres (stage 0 and hard
    /// bounds: zero).
    pub ey_slack_m: Vec<(f64, f64)>,
    /// Largest track slack, metres.
    pub max_ey_slack_m: f64,
    /// True when some track slack exceeds `slack_active_tol_m` (the car is predicted off track).
    pub slack_active: bool,
    /// True cost `J` of the returned trajectory (constants included).
    pub cost: f64,
    /// Interior-point iterations (phase I not included).
    pub iterations: u32,
    /// True when the active-set polish was accepted.
    pub polished: bool,
    /// Wall-clock time of the solve, seconds.
    pub solve_time_s: f64,
    /// Final residuals `(stationarity, primal feasibility, average complementarity)`.
    pub residuals: (f64, f64, f64),
    /// Multipliers `y` of the dynamics rows `x_{k+1} - A_k x_k - B_k u_k = D_k`, k = 0..N-1,
    /// in the sign convention `grad J + sum y' grad(row) = 0` (OSQP's).
    pub dual_dynamics: Vec<StateVector>,
    /// Multipliers of the track bounds per stage (positive: upper bound `w_l` active).
    pub dual_ey: Vec<f64>,
    /// Multipliers of the input boxes (positive: upper bound active).
    pub dual_u: Vec<InputVector>,
    /// Multipliers of the steering-step bounds `delta_k - delta_{k-1}` (positive: upper).
    pub dual_steer_step: Vec<f64>,
}

impl QpSolution {
    /// An empty solution for horizon `horizon` (status `NumericalError`, zero trajectories):
    /// the controller's buffer for the plan it follows.
    pub fn new(horizon: usize) -> Self {
        let n = horizon;
        Self {
            status: QpStatus::NumericalError,
            x: vec![StateVector::zeros(); n + 1],
            u: vec![InputVector::zeros(); n],
            ey_slack_m: vec![(0.0, 0.0); n + 1],
            max_ey_slack_m: 0.0,
            slack_active: false,
            cost: f64::NAN,
            iterations: 0,
            polished: false,
            solve_time_s: 0.0,
            residuals: (f64::NAN, f64::NAN, f64::NAN),
            dual_dynamics: vec![StateVector::zeros(); n],
            dual_ey: vec![0.0; n + 1],
            dual_u: vec![InputVector::zeros(); n],
            dual_steer_step: vec![0.0; n],
        }
    }

    /// Copies `other` into `self` without allocating (the controller keeps the last good plan
    /// this way, to shift it after a failed solve).
    ///
    /// # Panics
    /// If the horizons differ.
    #[track_caller]
    pub fn copy_from(&mut self, other: &QpSolution) {
        assert_eq!(
            self.horizon(),
            other.horizon(),
            "solutions of different horizons"
        );
        self.status = other.status;
        self.x.copy_from_slice(&other.x);
        self.u.copy_from_slice(&other.u);
        self.ey_slack_m.copy_from_slice(&other.ey_slack_m);
        self.max_ey_slack_m = other.max_ey_slack_m;
        self.slack_active = other.slack_active;
        self.cost = other.cost;
        self.iterations = other.iterations;
        self.polished = other.polished;
        self.solve_time_s = other.solve_time_s;
        self.residuals = other.residuals;
        self.dual_dynamics.copy_from_slice(&other.dual_dynamics);
        self.dual_ey.copy_from_slice(&other.dual_ey);
        self.dual_u.copy_from_slice(&other.dual_u);
        self.dual_steer_step.copy_from_slice(&other.dual_steer_step);
    }

    /// Horizon N.
    pub fn horizon(&self) -> usize {
        self.u.len()
    }

    /// The input to apply now, `u_0`.
    pub fn u0(&self) -> InputVector {
        self.u[0]
    }

    /// The first steering angle, rad.
    pub fn steer0_rad(&self) -> f64 {
        self.u[0][IDX_STEER]
    }

    /// Shifts the trajectory one step forward in place (`u_k <- u_{k+1}`, `x_k <- x_{k+1}`,
    /// the last entries repeated): the fallback plan after a failed solve, whose new `u[0]` is
    /// the previous plan's second input.
    pub fn shift_in_place(&mut self) {
        self.x.rotate_left(1);
        let n = self.x.len();
        self.x[n - 1] = self.x[n - 2];
        self.u.rotate_left(1);
        let m = self.u.len();
        if m >= 2 {
            self.u[m - 1] = self.u[m - 2];
        }
        self.ey_slack_m.rotate_left(1);
        self.ey_slack_m[n - 1] = self.ey_slack_m[n - 2];
    }
}
