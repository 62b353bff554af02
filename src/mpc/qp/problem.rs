//! The MPC QP's data, stage by stage, allocated once for a horizon and updated in place.

use nalgebra::{SMatrix, SVector};

use super::QpError;

/// State dimension: `x = [vx, vy, yaw_rate, e_psi, e_y, s]`.
pub const NX: usize = 6;
/// Input dimension: `u = [steer, a_x]`.
pub const NU: usize = 2;
/// Index of `e_y` in the state.
pub const IDX_EY: usize = 4;
/// Index of the steering angle in the input.
pub const IDX_STEER: usize = 0;
/// Index of the longitudinal acceleration in the input.
pub const IDX_ACCEL: usize = 1;

/// A state vector `[vx (m/s), vy (m/s), yaw_rate (rad/s), e_psi (rad), e_y (m), s (m)]`.
pub type StateVector = SVector<f64, NX>;
/// An input vector `[steer (rad), a_x (m/s^2)]`.
pub type InputVector = SVector<f64, NU>;
/// The state transition matrix `A_k` of one step.
pub type StateMatrix = SMatrix<f64, NX, NX>;
/// The input matrix `B_k` of one step.
pub type InputMatrix = SMatrix<f64, NX, NU>;

/// Cost weights: `sum_k (x_k - xref_k)' diag(w_x) (x_k - xref_k)` (terminal stage `w_x_terminal`)
/// `+ w_ddelta sum_k (delta_k - delta_{k-1})^2 + sum_k (u_k - uref_k)' diag(w_u) (u_k - uref_k)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostWeights {
    /// State weights for stages 1..N-1, in 1/(unit of the state)^2 (cost is dimensionless).
    pub w_x: [f64; NX],
    /// State weights for the terminal stage N.
    pub w_x_terminal: [f64; NX],
    /// Steering-rate weight per step, 1/rad^2.
    pub w_ddelta: f64,
    /// Input weights `[steer 1/rad^2, accel s^4/m^2]` (small or zero; the paper uses none).
    pub w_u: [f64; NU],
}

impl Default for CostWeights {
    /// The benchmark's (and the paper's) weights: `W = diag(1, 1, 10, 100, 10, 0.1)`,
    /// `w_ddelta = 1e4`, no input weights.
    fn default() -> Self {
        let w_x = [1.0, 1.0, 10.0, 100.0, 10.0, 0.1];
        Self {
            w_x,
            w_x_terminal: w_x,
            w_ddelta: 1.0e4,
            w_u: [0.0; NU],
        }
    }
}

/// Penalty of the slack that softens the track bounds: `l1 * sigma + l2 * sigma^2` per stage and
/// side, `sigma` in metres. `l1` larger than the bounds' multipliers makes the penalty exact
/// (no slack while the hard problem is feasible).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SoftPenalty {
    /// Linear penalty, 1/m.
    pub l1: f64,
    /// Quadratic penalty, 1/m^2.
    pub l2: f64,
}

impl Default for SoftPenalty {
    fn default() -> Self {
        Self {
            l1: 1.0e4,
            l2: 1.0e4,
        }
    }
}

/// The MPC QP of one control step (see the module docs of [`crate::mpc`] for the maths).
///
/// Allocated once for a horizon by [`MpcQp::new`]; the controller overwrites the stage data
/// in place every step (no allocation). Stage indices: dynamics, inputs and input bounds
/// `k = 0..N-1`; references and track bounds `k = 1..N` (stage 0 is the measured state).
#[derive(Debug, Clone)]
pub struct MpcQp {
    horizon: usize,
    x_init: StateVector,
    steer_prev_rad: f64,
    a: Vec<StateMatrix>,
    b: Vec<InputMatrix>,
    d: Vec<StateVector>,
    x_ref: Vec<StateVector>,
    u_ref: Vec<InputVector>,
    ey_min_m: Vec<f64>,
    ey_max_m: Vec<f64>,
    u_min: Vec<InputVector>,
    u_max: Vec<InputVector>,
    steer_step_max_rad: f64,
    weights: CostWeights,
    ey_soft: Option<SoftPenalty>,
}

/// Mutable access to the dynamics of one stage, for filling `A_k, B_k, D_k` in place.
pub struct StageDynamicsMut<'a> {
    /// `A_k`.
    pub a: &'a mut StateMatrix,
    /// `B_k`.
    pub b: &'a mut InputMatrix,
    /// `D_k` (affine term of the discretisation plus the GP offset).
    pub d: &'a mut StateVector,
}

impl MpcQp {
    /// A QP of horizon `horizon` with zero dynamics and reference, unbounded track and inputs,
    /// hard track bounds, no steering-step bound and the default weights.
    ///
    /// # Panics
    /// If `horizon` is 0 (a bug in the caller).
    pub fn new(horizon: usize) -> Self {
        assert!(horizon >= 1, "MPC horizon must be at least 1");
        let n = horizon;
        Self {
            horizon: n,
            x_init: StateVector::zeros(),
            steer_prev_rad: 0.0,
            a: vec![StateMatrix::zeros(); n],
            b: vec![InputMatrix::zeros(); n],
            d: vec![StateVector::zeros(); n],
            x_ref: vec![StateVector::zeros(); n + 1],
            u_ref: vec![InputVector::zeros(); n],
            ey_min_m: vec![f64::NEG_INFINITY; n + 1],
            ey_max_m: vec![f64::INFINITY; n + 1],
            u_min: vec![InputVector::repeat(f64::NEG_INFINITY); n],
            u_max: vec![InputVector::repeat(f64::INFINITY); n],
            steer_step_max_rad: f64::INFINITY,
            weights: CostWeights::default(),
            ey_soft: None,
        }
    }

    /// Horizon N (number of steps).
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Sets the initial state `x_0` and the previously applied steering angle `delta_{-1}`.
    pub fn set_initial(&mut self, x_init: &StateVector, steer_prev_rad: f64) {
        self.x_init = *x_init;
        self.steer_prev_rad = steer_prev_rad;
    }

    /// Sets `A_k, B_k, D_k` of step `k` (`0 <= k < N`).
    #[track_caller]
    pub fn set_dynamics(&mut self, k: usize, a: &StateMatrix, b: &InputMatrix, d: &StateVector) {
        self.a[k] = *a;
        self.b[k] = *b;
        self.d[k] = *d;
    }

    /// Mutable views of `A_k, B_k, D_k` (`0 <= k < N`), to write them in place.
    #[track_caller]
    pub fn dynamics_mut(&mut self, k: usize) -> StageDynamicsMut<'_> {
        StageDynamicsMut {
            a: &mut self.a[k],
            b: &mut self.b[k],
            d: &mut self.d[k],
        }
    }

    /// Sets the state reference of stage `k` (`1 <= k <= N`).
    #[track_caller]
    pub fn set_state_reference(&mut self, k: usize, x_ref: &StateVector) {
        assert!(
            k >= 1 && k <= self.horizon,
            "state reference stage {k} outside 1..=N"
        );
        self.x_ref[k] = *x_ref;
    }

    /// Sets the input reference of step `k` (`0 <= k < N`); it matters only with `w_u > 0`.
    #[track_caller]
    pub fn set_input_reference(&mut self, k: usize, u_ref: &InputVector) {
        self.u_ref[k] = *u_ref;
    }

    /// Sets the track bounds `w_r <= e_y,k <= w_l` of stage `k` (`1 <= k <= N`), metres, `e_y`
    /// positive to the left (so `ey_min_m` is the right edge, usually negative). Infinite
    /// values switch a side off.
    #[track_caller]
    pub fn set_ey_bounds(&mut self, k: usize, ey_min_m: f64, ey_max_m: f64) {
        assert!(
            k >= 1 && k <= self.horizon,
            "track bound stage {k} outside 1..=N"
        );
        self.ey_min_m[k] = ey_min_m;
        self.ey_max_m[k] = ey_max_m;
    }

    /// Sets the input box `u_min <= u_k <= u_max` of step `k` (`0 <= k < N`); infinite values
    /// switch a side off.
    #[track_caller]
    pub fn set_input_bounds(&mut self, k: usize, u_min: &InputVector, u_max: &InputVector) {
        self.u_min[k] = *u_min;
        self.u_max[k] = *u_max;
    }

    /// Bounds the steering change per step, `|delta_k - delta_{k-1}| <= steer_step_max_rad`
    /// (the steering-rate limit times `dt`); `f64::INFINITY` switches it off.
    pub fn set_steer_step_max(&mut self, steer_step_max_rad: f64) {
        self.steer_step_max_rad = steer_step_max_rad;
    }

    /// Sets the cost weights.
    pub fn set_weights(&mut self, weights: CostWeights) {
        self.weights = weights;
    }

    /// Softens the track bounds with the given slack penalty (`Some`), or makes them hard (`None`).
    pub fn set_ey_softening(&mut self, soft: Option<SoftPenalty>) {
        self.ey_soft = soft;
    }

    /// `x_0`.
    pub fn x_init(&self) -> &StateVector {
        &self.x_init
    }
    /// `delta_{-1}`, rad.
    pub fn steer_prev_rad(&self) -> f64 {
        self.steer_prev_rad
    }
    /// `A_k`.
    pub fn a(&self, k: usize) -> &StateMatrix {
        &self.a[k]
    }
    /// `B_k`.
    pub fn b(&self, k: usize) -> &InputMatrix {
        &self.b[k]
    }
    /// `D_k`.
    pub fn d(&self, k: usize) -> &StateVector {
        &self.d[k]
    }
    /// `xref_k` (`1 <= k <= N`).
    pub fn x_ref(&self, k: usize) -> &StateVector {
        &self.x_ref[k]
    }
    /// `uref_k`.
    pub fn u_ref(&self, k: usize) -> &InputVector {
        &self.u_ref[k]
    }
    /// Track bounds `(ey_min_m, ey_max_m)` of stage `k` (`1 <= k <= N`).
    pub fn ey_bounds(&self, k: usize) -> (f64, f64) {
        (self.ey_min_m[k], self.ey_max_m[k])
    }
    /// Input box `(u_min, u_max)` of step `k`.
    pub fn input_bounds(&self, k: usize) -> (&InputVector, &InputVector) {
        (&self.u_min[k], &self.u_max[k])
    }
    /// Steering change bound per step, rad (infinite when off).
    pub fn steer_step_max_rad(&self) -> f64 {
        self.steer_step_max_rad
    }
    /// Cost weights.
    pub fn weights(&self) -> &CostWeights {
        &self.weights
    }
    /// Slack penalty of the track bounds, `None` when they are hard.
    pub fn ey_softening(&self) -> Option<SoftPenalty> {
        self.ey_soft
    }

    /// State weights of stage `k` (`1 <= k <= N`).
    pub(crate) fn w_x(&self, k: usize) -> &[f64; NX] {
        if k == self.horizon {
            &self.weights.w_x_terminal
        } else {
            &self.weights.w_x
        }
    }

    /// The true cost `J` of a trajectory (states `x_0..x_N`, inputs `u_0..u_{N-1}`, track slacks
    /// per stage `(lower, upper)` in metres), constant terms included, so `J >= 0`.
    #[track_caller]
    pub fn cost(&self, x: &[StateVector], u: &[InputVector], slack_m: &[(f64, f64)]) -> f64 {
        let n = self.horizon;
        assert!(
            x.len() == n + 1 && u.len() == n && slack_m.len() == n + 1,
            "trajectory length"
        );
        let wt = &self.weights;
        let mut j = 0.0;
        for (k, (xk, xr)) in x.iter().zip(&self.x_ref).enumerate().skip(1) {
            let e = xk - xr;
            j += self
                .w_x(k)
                .iter()
                .zip(e.iter())
                .map(|(w, e)| w * e * e)
                .sum::<f64>();
        }
        let mut prev = self.steer_prev_rad;
        for (uk, ur) in u.iter().zip(&self.u_ref) {
            let dd = uk[IDX_STEER] - prev;
            j += wt.w_ddelta * dd * dd;
            prev = uk[IDX_STEER];
            let e = uk - ur;
            j += wt
                .w_u
                .iter()
                .zip(e.iter())
                .map(|(w, e)| w * e * e)
                .sum::<f64>();
        }
        if let Some(p) = self.ey_soft {
            for &(lo, hi) in &slack_m[1..] {
                j += p.l1 * (lo + hi) + p.l2 * (lo * lo + hi * hi);
            }
        }
        j
    }

    /// Checks that every datum is finite and every bound pair ordered; names the stage and field.
    pub fn validate(&self) -> Result<(), QpError> {
        let n = self.horizon;
        let finite = |field: &'static str, stage: usize, values: &[f64]| match values
            .iter()
            .find(|v| !v.is_finite())
        {
            Some(&value) => Err(QpError::NonFinite {
                field,
                stage,
                value,
            }),
            None => Ok(()),
        };
        finite("x_init", 0, self.x_init.as_slice())?;
        finite("steer_prev_rad", 0, &[self.steer_prev_rad])?;
        for k in 0..n {
            finite("A", k, self.a[k].as_slice())?;
            finite("B", k, self.b[k].as_slice())?;
            finite("D", k, self.d[k].as_slice())?;
            finite("u_ref", k, self.u_ref[k].as_slice())?;
            finite("x_ref", k + 1, self.x_ref[k + 1].as_slice())?;
            let names = ["steer", "accel"];
            for (i, name) in names.iter().enumerate() {
                let (lo, hi) = (self.u_min[k][i], self.u_max[k][i]);
                if !ordered(lo, hi) {
                    return Err(QpError::BoundsCrossed {
                        field: name,
                        stage: k,
                        lower: lo,
                        upper: hi,
                    });
                }
            }
            let (lo, hi) = (self.ey_min_m[k + 1], self.ey_max_m[k + 1]);
            if !ordered(lo, hi) {
                return Err(QpError::BoundsCrossed {
                    field: "ey",
                    stage: k + 1,
                    lower: lo,
                    upper: hi,
                });
            }
        }
        let w = &self.weights;
        let nonneg = |field: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(QpError::InvalidParameter {
                    field,
                    value: v,
                    fix: "pass a finite value >= 0",
                })
            }
        };
        for i in 0..NX {
            nonneg("weights.w_x", w.w_x[i])?;
            nonneg("weights.w_x_terminal", w.w_x_terminal[i])?;
        }
        nonneg("weights.w_ddelta", w.w_ddelta)?;
        for i in 0..NU {
            nonneg("weights.w_u", w.w_u[i])?;
        }
        if self.steer_step_max_rad.is_nan() || self.steer_step_max_rad <= 0.0 {
            return Err(QpError::InvalidParameter {
                field: "steer_step_max_rad",
                value: self.steer_step_max_rad,
                fix: "pass a positive bound, or f64::INFINITY to switch it off",
            });
        }
        if let Some(p) = self.ey_soft {
            nonneg("ey_soft.l1", p.l1)?;
            nonneg("ey_soft.l2", p.l2)?;
        }
        Ok(())
    }
}

/// `lo <= hi`, neither NaN, and neither infinite on the wrong side (a lower bound of `+inf`
/// leaves nothing feasible).
fn ordered(lo: f64, hi: f64) -> bool {
    lo <= hi && lo != f64::INFINITY && hi != f64::NEG_INFINITY
}
