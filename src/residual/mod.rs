//! Residual targets for planning and MPC: how wrong the nominal model is on recorded laps.
//!
//! Input: a lap table (Parquet, schema `pitwall.laps`, read by column name into [`LapData`])
//! and a vehicle file (the nominal model with its augmentations). Output: the residual table
//! (Parquet, schema `pitwall.residuals`), one row per usable sample, with the candidate
//! features beside the targets, and a per-state, per-lap summary (SQL in `queries/`).
//!
//! ## The two targets (seed paper, eqs. of `y^plan` and `y^MPC`)
//!
//! Planning, continuous time, units of the state derivative:
//!
//! ```text
//! y_plan_k = xdot_k - f(x_k, u_k)
//! ```
//!
//! with `xdot_k` the lap table's Savitzky–Golay derivatives (`vx_dot` ... `s_dot`).
//!
//! MPC, per step `dt` (default 0.05 s, the paper's 20 Hz), units of the state:
//!
//! ```text
//! y_mpc_k = x(t_k + dt) - (A_k x_k + B_k u_k + D_k),
//! A_k, B_k, D_k = linearisation of x + f(x, u) dt around (x_bar_k, u_bar_k)
//! ```
//!
//! The paper linearises around "a heuristic nominal trajectory" (the MPC's previous
//! solution). Offline there is no MPC solution, so pitwall uses **the measured state shifted
//! one MPC step**: `x_bar_k = x(t_k - dt)`, `u_bar_k = u(t_k - dt)`. The target therefore
//! contains the linearisation error `F(x_k, u_k) - F(x_bar) - A (x_k - x_bar) - B (u_k - u_bar)`
//! that an MPC warm-started one step late would see, as well as the model error of the Euler
//! step; [`LinearizationPoint::Current`] (`--linearize-at current`) removes the former.
//!
//! Sampling: `x(t +- dt)` is looked up within the row's contiguous segment; when `dt` is a
//! whole number of sample steps the lookup hits samples exactly, otherwise states and inputs
//! are interpolated linearly in time. Rows without a sample `dt` before and after in their
//! segment are dropped, as are rows slower than `--min-speed`.
//!
//! Arc length: `s` wraps at the lap line; differences use unwrapped progress `s_total` (the
//! lap table's column, or reconstructed from `s` and `s_dot`), so `mpc_ds` has no jump of one
//! lap length at the line. Curvature and grade under the car come from the lap table's
//! `kappa` and `grade_rad` ([`SampledRoad`]), so no track file is needed.

mod compute;
mod error;
pub mod io;
mod road;
pub mod summary;
pub mod synthetic;
mod table;

pub use compute::{
    LinearizationPoint, RESIDUAL_NAMES, ResidualConfig, ResidualDiagnostics, ResidualOutput,
    ResidualSet, compute, time_derivative,
};
pub use error::ResidualError;
pub use road::SampledRoad;
pub use table::{DERIVATIVE_COLUMNS, LapData, REQUIRED_COLUMNS, median_step};

#[cfg(test)]
mod tests;
