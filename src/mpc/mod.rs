//! Model-predictive tracking control with GP compensation.
//!
//! This module owns the paper's tracking MPC (Section IV-C/D): the structure-exploiting QP
//! solver the controller solves at every step ([`qp`]), the controller itself (state estimate,
//! reference, linearisation of the nominal model along the shifted previous solution, GP
//! offset, fallback: [`controller`]) and the closed loop against the plant behind
//! `pitwall drive` ([`drive`]).
//!
//! Input per control step: the linear time-varying prediction model
//! `x_{k+1} = A_k x_k + B_k u_k + D_k` (the GP mean enters `D_k` as a constant offset), the
//! reference `xref_k`, the track bounds and the input limits, written in place into a
//! [`qp::MpcQp`]. Output: the optimal input and state trajectories ([`qp::QpSolution`]), of
//! which the controller applies `u_0`.
//!
//! The QP (state `x = [vx, vy, yaw_rate, e_psi, e_y, s]`, input `u = [steer, a_x]`):
//! ```text
//! min  sum_{k=1..N} (x_k - xref_k)' W (x_k - xref_k) + w_ddelta sum_{k=0..N-1} (delta_k - delta_{k-1})^2
//!      (+ small input weights, + rho_1 sigma + rho_2 sigma^2 for the softened track bounds)
//! s.t. x_0 = x_init,  x_{k+1} = A_k x_k + B_k u_k + D_k,
//!      w_r,k - sigma_k <= e_y,k <= w_l,k + sigma_k,  u_min <= u_k <= u_max,
//!      |delta_k - delta_{k-1}| <= d_max (optional),   delta_{-1} = previously applied steer.
//! ```

pub mod controller;
pub mod drive;
mod error;
pub mod qp;

pub use controller::{MpcConfig, MpcController, QpStats};
pub use drive::{DriveConfig, DriveOutcome, MeanStd, TrackingStats, drive};
pub use error::MpcError;

#[cfg(test)]
mod tests;
