//! Errors of the MPC QP: bad problem data or settings. Non-convergence is not an error but a
//! [`super::QpStatus`].

/// What is wrong with a QP's data or the solver settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum QpError {
    /// A number in the problem data is NaN or infinite where a finite value is required.
    #[error(
        "MPC QP: `{field}` at stage {stage} is not finite ({value}): check the linearisation / reference that filled it"
    )]
    NonFinite {
        /// Which datum (`A`, `B`, `D`, `x_ref`, `x_init`, ...).
        field: &'static str,
        /// Stage index k.
        stage: usize,
        /// The offending value.
        value: f64,
    },
    /// A lower bound exceeds its upper bound (or one is NaN).
    #[error(
        "MPC QP: bounds `{field}` at stage {stage} are crossed (lower {lower} > upper {upper}): pass lower <= upper"
    )]
    BoundsCrossed {
        /// Which bound pair (`ey`, `steer`, `accel`).
        field: &'static str,
        /// Stage index k.
        stage: usize,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// A weight, penalty or limit is negative, NaN or infinite.
    #[error("MPC QP: `{field}` = {value} is invalid: {fix}")]
    InvalidParameter {
        /// Which parameter.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        fix: &'static str,
    },
    /// A solver setting is out of range.
    #[error("MPC QP settings: `{field}` = {value} is invalid: {fix}")]
    InvalidSetting {
        /// Which setting.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        fix: &'static str,
    },
}
