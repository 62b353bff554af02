//! Errors of the MPC controller and the closed-loop drive. A QP that does not converge is not
//! an error (the controller falls back and counts it); bad data and settings are.

use super::qp::QpError;
use crate::sim::SimError;

/// What can go wrong in `mpc`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MpcError {
    /// A setting of the controller is out of range.
    #[error("MPC setting `{field}` = {value}: must be {need}")]
    InvalidConfig {
        /// The setting (as named on the command line where there is a flag).
        field: &'static str,
        /// The value.
        value: f64,
        /// What is allowed, and the fix.
        need: String,
    },
    /// The plan does not fit the track or cannot be tracked.
    #[error("plan: {message}")]
    Plan {
        /// What is wrong and how to fix it.
        message: String,
    },
    /// The GP model has a feature the controller cannot evaluate on its nominal trajectory.
    #[error(
        "GP model: feature `{name}` is not available to the MPC (known: {known}); fit the MPC GP on features from that list (gp fit --features ...)"
    )]
    GpFeature {
        /// The feature name.
        name: String,
        /// The names the controller knows.
        known: String,
    },
    /// The GP model has an output that is not an MPC residual of a state.
    #[error(
        "GP model: output `{name}` is not an MPC residual (expected names like `mpc_dvy`, `mpc_dyaw_rate`); fit the GP with `--target mpc`"
    )]
    GpOutput {
        /// The output name.
        name: String,
    },
    /// QP data or solver settings are invalid.
    #[error(transparent)]
    Qp(#[from] QpError),
    /// The simulator refused its configuration.
    #[error(transparent)]
    Sim(#[from] SimError),
}
