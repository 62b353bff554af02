//! Errors of the diagnosis.

/// What can go wrong in `pitwall diagnose` (finding nothing is not an error: it is `none`).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DiagnoseError {
    /// Too few laps to hold one out.
    #[error(
        "{path}: {laps} lap(s) with samples faster than {min_speed_m_s} m/s; the diagnosis scores each candidate on a held-out lap, so it needs at least 2: record more laps"
    )]
    TooFewLaps {
        /// The lap table.
        path: String,
        /// Laps found.
        laps: usize,
        /// Speed threshold.
        min_speed_m_s: f64,
    },
    /// A setting is out of range.
    #[error("invalid setting `{name}` = {value}: {need}")]
    InvalidConfig {
        /// The setting.
        name: String,
        /// Its value.
        value: String,
        /// What is needed.
        need: String,
    },
    /// An unknown effect name.
    #[error("unknown effect `{name}`: use one of {known}")]
    UnknownEffect {
        /// The name given.
        name: String,
        /// The known names.
        known: String,
    },
    /// Identification failed.
    #[error("identifying {stage}: {source}")]
    Sysid {
        /// Which fit.
        stage: String,
        /// The cause.
        #[source]
        source: crate::sysid::SysidError,
    },
}
