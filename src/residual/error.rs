//! Errors of reading lap tables and computing residuals.

use std::path::PathBuf;

/// What can go wrong between a lap table and a residual table.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ResidualError {
    /// A column the computation needs is not in the table.
    #[error(
        "{path}: no column `{column}` ({need}); the lap table from `pitwall ingest` has it: re-run ingest or add the column"
    )]
    MissingColumn {
        /// The table.
        path: PathBuf,
        /// The missing column.
        column: String,
        /// What it is used for.
        need: String,
    },
    /// A column has a type that cannot be read as numbers (or strings, booleans).
    #[error("{path}: column `{column}` is {found}, expected {expected}")]
    WrongType {
        /// The table.
        path: PathBuf,
        /// The column.
        column: String,
        /// Its type.
        found: String,
        /// What was expected.
        expected: String,
    },
    /// Too few usable rows.
    #[error(
        "{path}: {have} usable rows ({why}); at least {need} are needed: record more data or lower `--min-speed`"
    )]
    TooFewRows {
        /// The table.
        path: PathBuf,
        /// Usable rows.
        have: usize,
        /// Rows needed.
        need: usize,
        /// Why rows were dropped.
        why: String,
    },
    /// The rows are not in time order.
    #[error(
        "{path}: column `t` goes backwards in {backward} of {steps} steps (first at usable row {row}): rows must be in time order within each source file; sort the table by source_file, t (e.g. `pitwall query` with ORDER BY) or re-run `pitwall ingest`"
    )]
    NotTimeOrdered {
        /// The table.
        path: PathBuf,
        /// Steps where `t` decreases.
        backward: usize,
        /// Steps within one source file.
        steps: usize,
        /// First usable row where it decreases (0-based, after dropped rows).
        row: usize,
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
    /// The residual table is not one pitwall wrote (wrong or newer schema).
    #[error(transparent)]
    Artefact(#[from] crate::artefact::ArtefactError),
    /// A log given where a lap table was expected could not be ingested (boxed: the log
    /// error is large and this one is returned everywhere).
    #[error(transparent)]
    Log(Box<crate::log::LogError>),
    /// A headerless Parquet file that is neither a lap table nor a log ingest can read.
    #[error(
        "{path}: neither a lap table (no column `{column}`) nor a log ingest can read ({log}); \
         give `pitwall ingest`'s lap table, or a log with the LOG_FORMAT.md columns (or a column map)"
    )]
    NotLapsOrLog {
        /// The file.
        path: PathBuf,
        /// The lap-table column it lacks.
        column: String,
        /// Why the log reader refused it.
        log: String,
    },
    /// Polars failed to read, query or write a table.
    #[error("{path}: {message}")]
    Table {
        /// The file (or `<memory>`).
        path: PathBuf,
        /// What polars said.
        message: String,
    },
}

impl From<crate::log::LogError> for ResidualError {
    fn from(e: crate::log::LogError) -> Self {
        Self::Log(Box::new(e))
    }
}

impl ResidualError {
    /// Wraps a polars error with the file it concerns.
    pub fn table(path: impl Into<PathBuf>, e: impl std::fmt::Display) -> Self {
        Self::Table {
            path: path.into(),
            message: e.to_string(),
        }
    }
}
