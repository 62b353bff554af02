//! Feature-correlation selection for the GP inputs (seed paper, Section V-B).
//!
//! Input: a residual table (`pitwall.residuals`), one target family (`plan` or `mpc`), and the
//! candidate features (the paper's `z_cand = [V_x, V_y, yaw_rate, delta, a_p, delta_dot,
//! a_p_dot]`, with `a_p` the pedal, or the acceleration command when the log has no pedal).
//! Output: a [`FeatureReport`]: for every residual and candidate, Pearson, Spearman and
//! distance correlation with block-bootstrap intervals ([`bootstrap`]), the partial
//! correlation given the other candidates ([`stats`]); the collinearity of the candidates
//! (correlation matrix, variance inflation factors `VIF_i = (R^-1)_ii`, condition number);
//! and a selection by greedy forward search on held-out fit gain ([`select`]), per residual
//! and jointly for the compensated residuals (`dvy`, `dyaw_rate`), compared with the paper's
//! choice `[vy, yaw_rate, steer]`.
//!
//! Why not "highest correlation wins" (the paper's wording): on closed-loop data steer, yaw
//! rate and `vx * yaw_rate` are nearly collinear, so all three correlate with a residual that
//! depends on one of them; a rank by correlation selects the twins. Forward selection with
//! held-out scoring by lap adds a twin only if it improves the prediction on an unseen lap.

pub mod bootstrap;
mod compute;
mod error;
pub mod io;
pub mod report;
pub mod select;
pub mod stats;
pub mod tables;

pub use compute::{
    Collinearity, FeatureConfig, FeatureInput, FeatureReport, Interval, NotSelected,
    PAPER_FEATURES, PaperComparison, Score, compute,
};
pub use error::FeatureError;

#[cfg(test)]
mod tests;
