//! Errors of reading and building a track.

use std::path::PathBuf;

/// What can go wrong reading or building a track.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The track file.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A line does not parse.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The track file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A value is NaN or infinite.
    #[error(
        "{path}:{line}: column `{column}` is {value}: every value must be a finite number (fix or drop the row)"
    )]
    NotFinite {
        /// The track file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: String,
        /// The offending value as text.
        value: String,
    },
    /// Longer than any circuit: a unit slip or a stray point.
    #[error(
        "{path}: track is {length_m:.0} m long; circuits of up to {max_m:.0} m are taken: are \
         the coordinates in metres?"
    )]
    TooLong {
        /// The track file.
        path: PathBuf,
        /// Its closed length (m).
        length_m: f64,
        /// The longest accepted (m).
        max_m: f64,
    },
    /// Too few points or too short to be a circuit.
    #[error("{path}: track too short: {what}; a circuit needs at least {need}")]
    TooShort {
        /// The track file.
        path: PathBuf,
        /// What was found.
        what: String,
        /// What is needed.
        need: String,
    },
    /// The last point is far from the first.
    #[error(
        "{path}: track is open: the last point is {gap_m:.1} m from the first (median point spacing {step_m:.1} m); \
         a TUM track CSV lists a closed circuit without repeating the first point: close the loop or pass a circuit"
    )]
    Open {
        /// The track file.
        path: PathBuf,
        /// Gap between last and first point.
        gap_m: f64,
        /// Median spacing of the points.
        step_m: f64,
    },
    /// The centre line crosses itself in a way no bridge explains.
    #[error(
        "{path}: centre line intersects itself at s = {s1_m:.0} m and s = {s2_m:.0} m ({why}); \
         check the point order near there"
    )]
    SelfIntersecting {
        /// The track file.
        path: PathBuf,
        /// Arc length of the first branch.
        s1_m: f64,
        /// Arc length of the second branch.
        s2_m: f64,
        /// Why this is not a legitimate crossover.
        why: String,
    },
    /// A track width is not positive.
    #[error("{path}:{line}: `{column}` = {value} m: track widths must be positive")]
    BadWidth {
        /// The track file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: String,
        /// The value.
        value: f64,
    },
}
