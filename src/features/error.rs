//! Errors of feature selection.

use std::path::PathBuf;

/// What can go wrong in `pitwall features`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FeatureError {
    /// The residual table lacks a column.
    #[error("{path}: no column `{column}` ({need})")]
    MissingColumn {
        /// The table.
        path: PathBuf,
        /// The column.
        column: String,
        /// What it is and how to get it.
        need: String,
    },
    /// Too few rows or blocks for the statistics.
    #[error("{path}: {have} usable rows in {blocks} blocks; need at least {need} rows ({why})")]
    TooFewRows {
        /// The table.
        path: PathBuf,
        /// Usable rows.
        have: usize,
        /// Blocks found.
        blocks: usize,
        /// Rows needed.
        need: usize,
        /// Why.
        why: String,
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
    /// Reading the residual table failed.
    #[error(transparent)]
    Residual(#[from] crate::residual::ResidualError),
    /// Writing an output failed.
    #[error(transparent)]
    Artefact(#[from] crate::artefact::ArtefactError),
}
