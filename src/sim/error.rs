//! Errors of the simulator: effect specifications, settings, recording.

use std::path::PathBuf;

/// What can go wrong in `sim`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// A token of an `--effects` list could not be understood.
    #[error("--effects `{spec}`: token `{token}`: {message}")]
    EffectsSpec {
        /// The whole specification.
        spec: String,
        /// The offending token.
        token: String,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// An effects TOML file could not be read or parsed.
    #[error("{path}: {message} (see data/effects/default.toml for the layout)")]
    EffectsFile {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        message: String,
    },
    /// An effect parameter is out of range.
    #[error("{source_name}: `{key}` = {value}: must be {need}")]
    InvalidEffect {
        /// Where the value came from (`--effects`, a file, the vehicle file).
        source_name: String,
        /// `effect.parameter`.
        key: String,
        /// The value.
        value: f64,
        /// What is allowed.
        need: String,
    },
    /// A simulator or driver setting is out of range.
    #[error("`{field}` = {value}: must be {need}")]
    InvalidConfig {
        /// The setting (as named on the command line).
        field: String,
        /// The value.
        value: f64,
        /// What is allowed, and the fix.
        need: String,
    },
    /// The recording could not be written.
    #[error("{path}: {message}")]
    Write {
        /// The output file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// The log writer failed (its message names the file).
    #[error(transparent)]
    Log(Box<crate::log::LogError>),
}
