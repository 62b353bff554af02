//! Errors of system identification.

/// What can go wrong in `pitwall sysid` (a fit that does not converge is not an error: it is
/// a status in the result).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SysidError {
    /// A name in `--free` is not a parameter.
    #[error(
        "unknown free parameter `{name}`: use {known} (groups: tire, tire_front, tire_rear, geometry)"
    )]
    UnknownParameter {
        /// The name given.
        name: String,
        /// The known names.
        known: String,
    },
    /// A free parameter belongs to an augmentation the vehicle file does not have.
    #[error(
        "free parameter `{name}` needs the `[effects.{effect}]` table in the vehicle file: add it (with a starting value) or drop `{name}` from --free"
    )]
    MissingEffect {
        /// The parameter.
        name: String,
        /// The effect table it lives in.
        effect: String,
    },
    /// The free set is empty.
    #[error("no free parameters: pass --free (default izz,tire,cxw,rx)")]
    NothingFree,
    /// Too few samples for the number of free parameters.
    #[error(
        "{have} usable samples (vx >= {min_speed_m_s} m/s, outside the held-out laps) for {n_free} free parameters: at least {need} are needed ({per_param} per parameter); record more laps, free fewer parameters, or pass --holdout-laps none"
    )]
    TooFewSamples {
        /// Usable samples.
        have: usize,
        /// Samples needed.
        need: usize,
        /// Free parameters.
        n_free: usize,
        /// Samples per parameter required.
        per_param: usize,
        /// The speed threshold.
        min_speed_m_s: f64,
    },
    /// A held-out lap is not in the data.
    #[error("held-out lap {lap} is not in the lap table (laps: {laps}); pick one of them")]
    UnknownLap {
        /// The lap asked for.
        lap: i32,
        /// The laps present.
        laps: String,
    },
    /// A setting is out of range.
    #[error("invalid setting `{name}` = {value}: {need}")]
    InvalidConfig {
        /// The setting.
        name: String,
        /// Its value.
        value: String,
        /// What is allowed.
        need: String,
    },
    /// The optimiser failed outright (not a non-convergence).
    #[error("optimiser failed: {0}")]
    Solver(String),
    /// Reading the lap table failed.
    #[error(transparent)]
    Residual(#[from] crate::residual::ResidualError),
    /// The vehicle file is bad.
    #[error(transparent)]
    Vehicle(#[from] crate::vehicle::VehicleError),
}
