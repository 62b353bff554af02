//! The MPC's quadratic program and its structure-exploiting interior-point solver.
//!
//! Owns: the QP data of one control step ([`MpcQp`], stage by stage, updated in place), the
//! solver ([`QpSolver`], a primal-dual Mehrotra interior point whose Newton systems are solved
//! by a Riccati recursion over the stages, with its preallocated workspace), the result
//! ([`QpSolution`], [`QpStatus`]) and the sparse OSQP-form view of the same QP with a Clarabel
//! cross-check ([`sparse`]).
//!
//! Input: `A_k, B_k, D_k` (k = 0..N-1), `xref_k` (k = 1..N), track bounds `w_r,k <= e_y,k <= w_l,k`
//! (hard, or soft with penalty `l1 sigma + l2 sigma^2`), input boxes, an optional bound on the
//! steering change per step, the initial state and the previously applied steering angle.
//! Output: `x_0..x_N`, `u_0..u_{N-1}`, slacks, multipliers, status and timing.
//!
//! The problem, with `delta_{-1}` the previous steering angle:
//! ```text
//! min_{x,u,sigma}  sum_{k=1..N} (x_k - xref_k)' W_k (x_k - xref_k) + w_ddelta sum_{k=0..N-1} (delta_k - delta_{k-1})^2
//!                  + sum_k (u_k - uref_k)' W_u (u_k - uref_k) + sum_k l1 (sigma_lo,k + sigma_hi,k) + l2 (sigma_lo,k^2 + sigma_hi,k^2)
//! s.t.  x_0 = x_init,   x_{k+1} = A_k x_k + B_k u_k + D_k,
//!       w_r,k - sigma_lo,k <= e_y,k <= w_l,k + sigma_hi,k,  sigma >= 0  (sigma = 0 when hard),
//!       u_min,k <= u_k <= u_max,k,   |delta_k - delta_{k-1}| <= d_max.
//! ```
//!
//! Why hand-written: a general sparse interior point (Clarabel) takes about 1.1 ms on the N = 30
//! benchmark QP, above the 0.3 ms target; the stage structure cuts each Newton step to O(N)
//! small dense operations (see [`solver`]).

mod error;
pub mod io;
mod problem;
mod riccati;
mod settings;
mod solution;
pub mod solver;
pub mod sparse;

pub use error::QpError;
pub use problem::{
    CostWeights, IDX_ACCEL, IDX_EY, IDX_STEER, InputMatrix, InputVector, MpcQp, NU, NX,
    SoftPenalty, StageDynamicsMut, StateMatrix, StateVector,
};
pub use settings::QpSettings;
pub use solution::{QpSolution, QpStatus};
pub use solver::QpSolver;

#[cfg(test)]
mod tests;
