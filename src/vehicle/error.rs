//! Errors of vehicle files.

use std::path::PathBuf;

/// What can go wrong with a vehicle parameter file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VehicleError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML for a vehicle (missing or unknown key, wrong type, schema).
    #[error("{path}: {message} (see data/vehicles/audi-tt-cup.toml for the layout)")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        message: String,
    },
    /// A value is out of range.
    #[error("{path}: `{key}` = {value}: must be {need}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted key.
        key: String,
        /// The value.
        value: f64,
        /// What is allowed.
        need: String,
    },
    /// The file could not be written.
    #[error("{path}: {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
}
