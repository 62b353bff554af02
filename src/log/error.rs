//! Errors of reading, checking and ingesting recorded logs.
//!
//! Every message names the file, the signal or record that failed, and what to do about it.

use std::path::PathBuf;

/// Errors of the `log` module.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LogError {
    /// An I/O failure on `path`.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file has zero bytes (or no data rows).
    #[error("{path}: the file is empty ({what}): pass a log that holds samples")]
    Empty {
        /// The file.
        path: PathBuf,
        /// What was found.
        what: String,
    },
    /// The path is a directory without any MCAP bag in it.
    #[error(
        "{path}: directory holds no .mcap file{extra}: pass a rosbag2 directory recorded with \
         `ros2 bag record -s mcap`, or the .mcap, .csv or .parquet file itself"
    )]
    NoBag {
        /// The directory.
        path: PathBuf,
        /// Extra explanation (e.g. a sqlite3 bag was found).
        extra: String,
    },
    /// The output file's extension is not one pitwall writes logs as.
    #[error("{path}: cannot write a log as `{ext}`: name the output .mcap, .csv or .parquet")]
    UnknownOutputFormat {
        /// The file.
        path: PathBuf,
        /// The extension found.
        ext: String,
    },
    /// The file extension is not one pitwall reads.
    #[error(
        "{path}: unknown log format `{ext}`: pass a .mcap, .csv or .parquet file or a rosbag2 directory"
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// The extension found.
        ext: String,
    },
    /// The MCAP container is malformed before any message could be read.
    #[error(
        "{path}: not a readable MCAP file ({message}) at byte {offset}: check that the file is MCAP and was copied completely"
    )]
    Mcap {
        /// The file.
        path: PathBuf,
        /// Byte offset where reading failed.
        offset: u64,
        /// What failed.
        message: String,
    },
    /// A chunk's CRC does not match its content.
    #[error(
        "{path}: the chunk at byte {offset} fails its CRC or decompression check ({message}; its messages span \
         t = {start_s:.3}..{end_s:.3} s of log time): the file is corrupt; copy it again from the \
         recorder, or pass --skip-bad-chunks to drop that chunk's messages and keep the rest"
    )]
    BadChunkCrc {
        /// The file.
        path: PathBuf,
        /// Byte offset of the chunk record.
        offset: u64,
        /// The check that failed.
        message: String,
        /// First message log time in the chunk (s).
        start_s: f64,
        /// Last message log time in the chunk (s).
        end_s: f64,
    },
    /// A required channel (MCAP topic) is missing.
    #[error("{path}: no channel `{topic}` ({what}); channels found: {found}: {fix}")]
    MissingChannel {
        /// The file.
        path: PathBuf,
        /// The topic looked for.
        topic: String,
        /// What the topic carries.
        what: String,
        /// The channels that exist, `topic [schema, encoding]`.
        found: String,
        /// The fix.
        fix: String,
    },
    /// A required column is missing from a CSV or Parquet file.
    #[error("{path}: no column `{column}` for signal `{signal}`; columns found: {found}: {fix}")]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The signal (LOG_FORMAT name).
        signal: String,
        /// The column looked for.
        column: String,
        /// Columns that exist.
        found: String,
        /// The fix.
        fix: String,
    },
    /// A message or row could not be decoded.
    #[error("{path}: {what} could not be decoded: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Which message or row (e.g. "message 12 on /vehicle/state").
        what: String,
        /// What is wrong and the fix.
        message: String,
    },
    /// Time stamps go backwards.
    #[error(
        "{path}: time stamps of {stream} go backwards at sample {index} (t = {t_s:.6} s after \
         {t_prev_s:.6} s): sort the log by time, or split it where the recorder restarted"
    )]
    NonMonotonic {
        /// The file.
        path: PathBuf,
        /// The stream (topic or "rows").
        stream: String,
        /// Sample index (0-based).
        index: usize,
        /// The time stamp before.
        t_prev_s: f64,
        /// The offending time stamp.
        t_s: f64,
    },
    /// Two samples share a time stamp.
    #[error(
        "{path}: time stamp t = {t_s:.6} s of {stream} repeats at samples {index_prev} and \
         {index}: remove the duplicate samples (time stamps must be strictly increasing)"
    )]
    DuplicateTime {
        /// The file.
        path: PathBuf,
        /// The stream (topic or "rows").
        stream: String,
        /// First index.
        index_prev: usize,
        /// Second index.
        index: usize,
        /// The repeated time stamp.
        t_s: f64,
    },
    /// A required signal holds NaN or infinite values.
    #[error(
        "{path}: signal `{signal}` has {count} NaN/inf values (first at sample {first_index}, \
         t = {first_t_s:.3} s): drop or fill those samples before ingest"
    )]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The signal.
        signal: String,
        /// How many.
        count: usize,
        /// Index of the first one.
        first_index: usize,
        /// Its time stamp.
        first_t_s: f64,
    },
    /// The steering angle looks like degrees (or a steering-wheel angle).
    #[error(
        "{path}: `steer` exceeds 1.2 rad (69 deg) for {longest_s:.2} s in a row (max |steer| = \
         {max_abs:.2}): this looks like degrees or a steering-wheel angle; give a column map \
         (--columns map.toml) with `unit = \"deg\"` for steer, or `scale = 1/steering_ratio` \
         for a steering-wheel angle (see data/columns/README.md)"
    )]
    SteerLooksLikeDegrees {
        /// The file.
        path: PathBuf,
        /// Largest |steer| found.
        max_abs: f64,
        /// Longest stretch above 1.2 rad (s).
        longest_s: f64,
    },
    /// Units that contradict each other (a time base in ms or ns, a yaw rate in deg/s).
    #[error("{path}: {message}")]
    Units {
        /// The file.
        path: PathBuf,
        /// What disagrees, the likely unit and the fix.
        message: String,
    },
    /// The log never goes round the track.
    #[error(
        "{path}: no complete lap: the car covered {covered_m:.0} m of progress along the \
         {track_length_m:.0} m track ({crossings} start-line crossings, two are needed); record \
         at least one full lap, check that --track is the circuit this log was driven on, or \
         pass --allow-partial to keep the partial laps"
    )]
    NoCompleteLap {
        /// The file.
        path: PathBuf,
        /// Progress covered (m).
        covered_m: f64,
        /// Track length (m).
        track_length_m: f64,
        /// Start-line crossings found.
        crossings: usize,
    },
    /// The car is far from the track: wrong track or wrong frame.
    #[error(
        "{path}: the car is {median_abs_e_y_m:.1} m from the track centre line (median |e_y|): \
         the log was not driven on this track, or its x/y are in another frame; pass the right \
         --track (same frame as the log)"
    )]
    OffTrack {
        /// The file.
        path: PathBuf,
        /// Median lateral distance (m).
        median_abs_e_y_m: f64,
    },
    /// Too few samples for the processing (e.g. shorter than the derivative window).
    #[error("{path}: {message}")]
    TooShort {
        /// The file.
        path: PathBuf,
        /// What is short and the fix.
        message: String,
    },
    /// A column map (TOML) is invalid.
    #[error("{path}: bad column map: {message}")]
    ColumnMap {
        /// The map file.
        path: PathBuf,
        /// What is wrong and the fix.
        message: String,
    },
    /// Invalid settings.
    #[error("invalid setting: {0}")]
    Config(String),
    /// A Parquet/CSV engine (polars) failure.
    #[error("{path}: {message}")]
    Table {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// A lap-table artefact problem (header, version).
    #[error(transparent)]
    Artefact(#[from] crate::artefact::ArtefactError),
}

impl LogError {
    /// An I/O error on `path`.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// A polars failure on `path`.
    pub fn table(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        Self::Table {
            path: path.to_path_buf(),
            message: e.to_string(),
        }
    }
}
