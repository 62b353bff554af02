//! Missing-effect discovery: where model and measurement disagree, which named effect explains
//! it, with what magnitude, and how much of the gap it closes.
//!
//! Input: a lap table ([`crate::residual::LapData`]), the nominal vehicle file and a
//! [`DiagnoseConfig`]. Output: a [`Diagnosis`] (effects found with fitted parameters, standard
//! errors, scores and ambiguities; every candidate of every greedy round; held-out residual
//! RMS per state before and after; open-loop replays; the augmented vehicle) and, from
//! [`locate`], where along the track and in which operating regime the residual lives.
//! The core, [`diagnose`], is a pure function; [`report`] writes figures and Markdown.
//!
//! ## Method
//! 1. **Nominal identification** ([`crate::sysid::identify`], equation error then 1 s
//!    simulation error): yaw inertia and the tyre `B, C, mu`, so that a parameter error is
//!    not taken for a missing effect.
//! 2. **Candidates** ([`effects`]): each effect of `../shared/spec/EFFECTS.md` as a physical
//!    augmentation of the model, fitted on the training laps jointly with the nominal
//!    parameters (sysid's Levenberg–Marquardt with num-dual Jacobians; signal time constants
//!    by Brent's method, profiles by linear least squares, each followed by a refit of the
//!    nominal parameters).
//! 3. **Score** on the held-out lap (the last complete lap): with per-state Gaussian residuals
//!    `2 ln LR = N_eff sum_j ln(SSE_base,j / SSE_cand,j)` for `vx', vy', yaw_rate'`, with
//!    `N_eff = N / tau` (`tau` the integrated autocorrelation time of the candidate's held-out
//!    residuals: neighbouring Savitzky–Golay derivatives are not independent), and the BIC
//!    difference `score = 2 ln LR - k ln N_eff` (`k` parameters added). An effect is
//!    significant when `score > 0`; the best significant one is added.
//! 4. **Ambiguity and collinearity**: other significant candidates whose gain reaches
//!    `ambiguity_fraction` of the best's, or whose signature (the change of `f` they make,
//!    scaled per state) has `|cos| >= collinearity_threshold` with the best's on the training
//!    rows (in closed loop, speed, acceleration and steering move together), are reported in
//!    `ambiguous_with`: the name is given with that caveat, not as a certainty.
//! 5. **Greedy**: repeat from the augmented vehicle up to `max_effects`; stop when nothing is
//!    significant (`none` when that happens in the first round).

mod effects;
mod error;
pub mod eval;
mod locate;
pub mod report;
mod search;

pub use effects::{Effect, Kind};
pub use error::DiagnoseError;
pub use locate::{Localization, RegimeBin, Segment, locate};
pub use search::{
    CandidateScore, DiagnoseConfig, Diagnosis, EffectParam, FoundEffect, Round, diagnose,
};

#[cfg(test)]
mod tests;
