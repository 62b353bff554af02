//! Errors of the GP module: bad data, bad settings, numerical failure, artefact problems.

use std::path::PathBuf;

use crate::artefact::ArtefactError;

/// Everything that can go wrong when fitting, saving, loading or using a GP.
///
/// Shape mismatches between arguments of the library API are caller bugs and panic; this enum
/// covers bad data and bad files, each message naming the field and the fix.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GpError {
    /// Fewer rows than the fit needs.
    #[error(
        "{context}: {rows} rows, at least {min} are needed: collect more data or lower the minimum"
    )]
    TooFewRows {
        /// What was being fitted (file or data set name).
        context: String,
        /// Rows found.
        rows: usize,
        /// Rows needed.
        min: usize,
    },
    /// A feature or output value is NaN or infinite.
    #[error(
        "{context}: column `{column}` has a non-finite value ({value}) at row {row}: drop or repair that row"
    )]
    NonFinite {
        /// What was being fitted.
        context: String,
        /// The column.
        column: String,
        /// Zero-based row index.
        row: usize,
        /// The value found.
        value: f64,
    },
    /// A column's values are finite but so large that its mean or spread overflows.
    #[error(
        "{context}: column `{column}` has a value ({value}) at row {row} so large that the \
         column's spread overflows: drop or repair that row (or rescale the column)"
    )]
    Overflow {
        /// What was being fitted.
        context: String,
        /// The column.
        column: String,
        /// Zero-based row of the largest magnitude.
        row: usize,
        /// The value found there.
        value: f64,
    },
    /// CG failed and the exact fallback is too large (points or memory).
    #[error(
        "output `{output}`: CG did not converge (relative residual {relative_residual:.2e} after \
         {iterations} iterations), and {n} points are too many for the exact fallback (more \
         than 16384, or a dense factor beyond max_dense_gib = {limit_gib} GiB): raise \
         cg_max_iters, or tune the hyperparameters on more points (--max-hyper)"
    )]
    CgFailed {
        /// The output.
        output: String,
        /// Training points.
        n: usize,
        /// CG iterations run.
        iterations: usize,
        /// Its final relative residual.
        relative_residual: f64,
        /// The dense-memory limit (GiB).
        limit_gib: f64,
    },
    /// A feature (or output) has zero spread, so it cannot be standardised.
    #[error(
        "{context}: column `{column}` is constant ({value}): drop it from the feature or output list"
    )]
    Constant {
        /// What was being fitted.
        context: String,
        /// The column.
        column: String,
        /// Its only value.
        value: f64,
    },
    /// A setting is out of range.
    #[error("invalid GP setting `{field}`: {message}")]
    InvalidConfig {
        /// The setting.
        field: &'static str,
        /// What is wrong and what to use instead.
        message: String,
    },
    /// The Gram matrix stayed indefinite after the largest jitter the policy allows.
    #[error(
        "Gram matrix of output `{output}` ({n} points) is not positive definite even with jitter {jitter:.3e}: \
         the data may contain duplicated inputs with conflicting outputs; raise `jitter.max_rel` or the noise floor"
    )]
    NotPositiveDefinite {
        /// The output.
        output: String,
        /// Matrix size.
        n: usize,
        /// Largest jitter tried (standardised units).
        jitter: f64,
    },
    /// The dense path would need more memory than allowed.
    #[error(
        "dense Cholesky on {n} points needs {need_gib:.1} GiB (limit {limit_gib:.1} GiB): use `--solver cg` or `--solver auto`"
    )]
    TooLargeForDense {
        /// Number of points.
        n: usize,
        /// Memory the dense factor needs.
        need_gib: f64,
        /// The configured limit.
        limit_gib: f64,
    },
    /// No hyperparameter restart produced a usable optimum.
    #[error(
        "output `{output}`: every hyperparameter restart failed ({message}); check the data for outliers"
    )]
    HyperparameterFit {
        /// The output.
        output: String,
        /// The last failure.
        message: String,
    },
    /// A model file's feature names are not the ones the caller asked for.
    #[error(
        "{path}: model features are [{found}] but [{expected}] were requested: refit the model with these features or pass the model's"
    )]
    FeatureMismatch {
        /// The model file.
        path: PathBuf,
        /// What the caller asked for (comma separated).
        expected: String,
        /// What the file holds (comma separated).
        found: String,
    },
    /// A model file is internally inconsistent (hand-edited or truncated).
    #[error("{path}: {message}: re-create the model with `pitwall gp fit`")]
    CorruptModel {
        /// The model file.
        path: PathBuf,
        /// What is inconsistent.
        message: String,
    },
    /// The header or body of an artefact could not be read or written.
    #[error(transparent)]
    Artefact(#[from] ArtefactError),
    /// A data table could not be read or lacks a column.
    #[error(transparent)]
    Table(#[from] crate::report::ReportError),
}
