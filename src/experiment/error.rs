//! Errors of the experiment: bad settings, an output folder of another experiment, and the
//! stages it runs (planning, driving, ingest, residuals, GP fits, reports).

use std::path::PathBuf;

/// What can go wrong in an experiment.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExperimentError {
    /// A setting is out of range.
    #[error("experiment setting `{field}` = {value}: {need}")]
    BadConfig {
        /// The setting (the CLI flag without dashes).
        field: &'static str,
        /// The value given.
        value: String,
        /// What is allowed.
        need: String,
    },
    /// The output folder holds another experiment (or one without `--resume`).
    #[error("{path}: {message}")]
    OutputFolder {
        /// `experiment.json` of the folder.
        path: PathBuf,
        /// What differs and the fix.
        message: String,
    },
    /// An artefact of a finished iteration is missing or unreadable on resume.
    #[error("{path}: {message}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong and the fix.
        message: String,
    },
    /// A stage failed at a given point of the experiment.
    #[error("trial {trial}, {method}, iteration {iteration}, {stage}: {message}")]
    Stage {
        /// Trial (0-based).
        trial: usize,
        /// Method name.
        method: String,
        /// Iteration.
        iteration: usize,
        /// Stage (`plan`, `drive`, `ingest`, `residuals`, `gp fit`).
        stage: &'static str,
        /// The stage's error.
        message: String,
    },
    /// Planning failed.
    #[error(transparent)]
    Plan(Box<crate::plan::PlanError>),
    /// A GP file could not be read or written.
    #[error(transparent)]
    Gp(Box<crate::gp::GpError>),
    /// A lap table could not be read or written.
    #[error(transparent)]
    Log(Box<crate::log::LogError>),
    /// A residual computation failed.
    #[error(transparent)]
    Residual(Box<crate::residual::ResidualError>),
    /// A report could not be written.
    #[error(transparent)]
    Report(Box<crate::report::ReportError>),
    /// An artefact could not be written or read.
    #[error(transparent)]
    Artefact(#[from] crate::artefact::ArtefactError),
}

macro_rules! boxed_from {
    ($($variant:ident: $ty:ty),*) => {$(
        impl From<$ty> for ExperimentError {
            fn from(e: $ty) -> Self {
                ExperimentError::$variant(Box::new(e))
            }
        }
    )*};
}

// Boxed: the stage errors are large and an experiment's Result is passed around a lot.
boxed_from!(
    Plan: crate::plan::PlanError,
    Gp: crate::gp::GpError,
    Log: crate::log::LogError,
    Residual: crate::residual::ResidualError,
    Report: crate::report::ReportError
);
