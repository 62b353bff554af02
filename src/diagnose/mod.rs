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
//!    simulation error): yaw inertia and the tyre `B, mu`, so that a parameter error is
//!    not taken for a missing effect.
//! 2. **Candidates** ([`effects`]): each effect of `../shared/spec/EFFECTS.md` as a physical
//!    augmentation of the model, fitted on the training laps (sysid's Levenberg–Marquardt with
//!    num-dual Jacobians and its simulation-error refinement; signal time constants by
//!    Brent's method on the simulation error; profiles by least squares on one-step
//!    prediction errors). The chosen one is refitted jointly with the nominal parameters (a
//!    signal effect by a fixed-point iteration of nominal identification and Brent fit,
//!    extrapolated by Steffensen's method).
//! 3. **Score** on the held-out lap (the last complete lap), by the 1 s simulation error
//!    ([`eval::sim_residuals`]: windows start at the measured state and integrate the recorded
//!    inputs; no differentiated data). The equation error is not used for scoring: the
//!    Savitzky–Golay derivatives smooth every step of a 20 Hz command, and a steering lag,
//!    say, "explains" that smoothing on laps with nothing missing. With per-state Gaussian
//!    residuals `2 ln LR = N_eff sum_j ln(SSE_base,j / SSE_cand,j)` for `vx, vy, yaw_rate`,
//!    `N_eff = N / tau` (`tau` the integrated autocorrelation time of the candidate's held-out
//!    residuals: errors within a window are not independent), and the BIC difference
//!    `score = 2 ln LR - k ln N_eff` (`k` parameters added). Screening fits each candidate's
//!    own parameters with the nominal ones held; the best significant one, and every other
//!    significant one whose signature is collinear with it (step 4), is refitted jointly with
//!    the nominal parameters, and the best joint score is added if it is still significant.
//! 4. **Ambiguity and collinearity**: other significant candidates whose score is within
//!    `ambiguity_margin` (10) of the best's, or whose signature (the change of `f` they make,
//!    scaled per state) has `|cos| >= collinearity_threshold` with the best's on the training
//!    rows (in closed loop, speed, acceleration and steering move together), are reported in
//!    `ambiguous_with`: the name is given with that caveat, not as a certainty.
//! 5. **Greedy**: repeat from the augmented vehicle up to `max_effects`; stop when nothing is
//!    significant (`none` when that happens in the first round).
//! 6. **Gap**: held-out RMS per state before and after, of the simulation error (the JSON's
//!    `gap_before`/`gap_after`) and of the equation error (`*_equation_error`), and open-loop
//!    replays of the held-out lap.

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
