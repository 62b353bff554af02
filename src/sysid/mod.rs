//! Nominal parameter identification: from recorded laps and a starting vehicle file to an
//! identified vehicle file with uncertainties.
//!
//! Input: a lap table ([`crate::residual::LapData`]), a vehicle file, the free parameters
//! ([`ParamId`]; default `izz, tire, cxw, rx`: mass and geometry are measured on a real car),
//! and a [`SysidConfig`]. Output: a [`SysidResult`] (identified [`VehicleParams`](crate::vehicle::VehicleParams), estimates
//! with standard errors, correlation matrix, identifiability, solver log, validation on
//! held-out laps, open-loop replay). The core, [`identify`], is a pure function: no files, no
//! clock; `pitwall diagnose` calls it with its own free set and augmented vehicles.
//!
//! ## Method
//! 1. **Equation error** on the derivative residuals of the fitted states (default `vx, vy,
//!    yaw_rate`):
//!    `min_p sum_i sum_j w_j^2 (xdot_ij - f_j(x_i, u_i; theta(p)))^2`, parameters scaled to
//!    dimensionless `p` ([`params`]), solved by Levenberg–Marquardt ([`lm`]) through argmin's
//!    `Executor`, then re-solved with `w_j = 1 / RMS_j` re-estimated at the solution (each
//!    state counts by its own noise level, not its units).
//! 2. **Simulation error** over short horizons (default 1 s; `--shooting-horizon 0` skips
//!    it): windows start from the measured state and are integrated with RK4 and the
//!    recorded inputs; the same solver refines `p` ([`problem`]). It uses no differentiated
//!    data. That matters: Savitzky–Golay derivatives smooth the jumps of `xdot` at the steps
//!    of a 20 Hz command, which the equation error then explains with the wrong parameters
//!    (on laps of the plant with every effect off, equation error alone put the yaw inertia
//!    19 % high and the drag 27 % low; the refinement brought both within 0.2 %). Its nodes
//!    are pinned to the measured (noisy) states, so residuals within a window are correlated
//!    and its standard errors are optimistic.
//! 3. **Uncertainty**: `Cov(p) = s^2 (J^T W J)^-1` with `s^2 = 2 c / (N - n)` at the solution
//!    (Gauss–Newton covariance), mapped to `theta` by the transform's derivative; the
//!    correlation matrix follows. Samples are correlated in time (Savitzky–Golay derivatives),
//!    so these standard errors are optimistic by about the square root of the reported
//!    integrated autocorrelation time.
//! 4. **Identifiability**: the information matrix `J^T W J` scaled to unit diagonal; when its
//!    smallest eigenvalue falls below `tol_identifiable` times the largest, the eigenvector
//!    names the combination of (relative) parameter changes the data cannot see, e.g.
//!    `B` against `mu` when only the cornering stiffness `B C mu F_z` is excited.
//! 5. **Validation**: equation-error RMS per state on held-out laps (default the last lap)
//!    before and after, and an open-loop replay of one held-out lap's recorded inputs.
//!
//! Jacobians with respect to parameters are exact, from num-dual through
//! [`crate::vehicle::ModelParams`]`<Dual64>`.

mod error;
mod fit;
pub mod io;
pub mod lm;
pub mod params;
pub mod problem;

pub use error::SysidError;
pub use fit::{
    Holdout, Identifiability, ParamEstimate, Replay, ShootingConfig, StageLog, SysidConfig,
    SysidResult, identify,
};
pub use params::{DEFAULT_FREE, ParamId, parse_free};

#[cfg(test)]
mod tests;
