//! Recorded logs: readers (MCAP with JSON, ROS 2 bags with CDR, CSV, Parquet), writers, the
//! ingest processing, and the lap table every later stage reads.
//!
//! Input: log files per `../shared/spec/LOG_FORMAT.md` (or a rosbag2 directory, or a tabular
//! log plus a column map) and a track. Output: a [`LapTable`] (Parquet, schema
//! `pitwall.laps` v1) and a per-lap [`LapSummary`] table (`<out>.laps.parquet`, schema
//! `pitwall.lap_summary` v1), both with the pitwall header in the Parquet key-value metadata
//! `pitwall`.
//!
//! ```text
//!  .mcap (JSON) ─┐ mcap_json::read_mcap          raw::RawLog          process::process_log
//!  .mcap (CDR) ──┤ (ros2 decoders)          ──►  state @ own rate ──► 0 check/repair
//!  bag dir ──────┤ ros2::bag_files                control @ own rate   1 align (ZOH)
//!  .csv/.parquet ┘ tabular::read_tabular (+map)                        2 resample
//!                                                                      3 unwrap heading
//!                                     table::LapTable ◄─────────────── 4 Frenet projection
//!                                     table::LapSummary                5 laps, 6 SG derivatives,
//!                                                                      7 summary
//! ```
//!
//! ## Lap table columns (one row per resampled sample, f64 unless noted)
//! | column | unit | meaning |
//! |---|---|---|
//! | `t` | s | time since the first sample of the file |
//! | `x`, `y` | m | CoG position (track frame) |
//! | `psi` | rad | heading, unwrapped (continuous) |
//! | `vx`, `vy` | m/s | body velocities |
//! | `yaw_rate` | rad/s | yaw rate |
//! | `steer` | rad | front road-wheel angle (held command for MCAP logs) |
//! | `accel_cmd` | m/s^2 | longitudinal acceleration command |
//! | `pedal`, `ax`, `ay` | 1, m/s^2 | optional signals, null when the log lacks them |
//! | `lap` | i32 | 0 before the first start-line crossing, then 1, 2, ... (per file) |
//! | `lap_complete` | bool | the sample's lap starts and ends at a crossing |
//! | `lap_time_s` | s | time since the lap started (since the file start in lap 0) |
//! | `s` | m | arc length on the centre line, in [0, L) |
//! | `s_total` | m | unwrapped progress (grows by L per lap) |
//! | `e_y` | m | lateral offset, positive left |
//! | `e_psi` | rad | `psi - psi_track(s)`, wrapped to (-pi, pi] |
//! | `kappa` | 1/m | centre-line curvature at `s`, positive left |
//! | `grade_rad`, `bank_rad` | rad | road grade and bank at `s` (0 when the track has none) |
//! | `vx_dot`, `vy_dot`, `yaw_rate_dot` | m/s^2, m/s^2, rad/s^2 | Savitzky–Golay derivatives |
//! | `e_psi_dot`, `e_y_dot`, `s_dot` | rad/s, m/s, m/s | Savitzky–Golay derivatives |
//! | `source_file` | str | the log the row came from |
//! | *extra* | | columns passed through from CSV/Parquet logs (column map `[extra]`, or unmapped numeric columns), linearly resampled |
//!
//! ## Per-lap summary columns
//! `lap` (i32), `lap_complete` (bool), `t_start_s` (s, interpolated crossing time),
//! `lap_time_s` (s; time covered for a partial lap), `distance_m` (driven x/y path length),
//! `max_speed_m_s` (`max sqrt(vx^2 + vy^2)`), `max_abs_ay_m_s2` (`max |vy_dot + vx yaw_rate|`),
//! `samples` (i64), `source_file` (str), and the added `progress_m` (progress along the centre
//! line; the track length for a complete lap).

mod chunk;
mod error;
pub mod mcap_json;
pub mod process;
pub mod raw;
pub mod ros2;
pub mod table;
pub mod tabular;
pub mod write;

use std::path::{Path, PathBuf};

pub use error::LogError;
pub use mcap_json::{McapOptions, ReadOutcome};
pub use process::{ProcessConfig, Projection, TrackGeometry};
pub use raw::{ControlSample, ExtraChannel, ExtraColumn, ExtraMessage, RawLog, StateSample};
pub use table::{LapSummary, LapTable};
pub use tabular::ColumnMap;
pub use write::{write_log, write_ros2_mcap};

/// How to read logs.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// MCAP topics and chunk handling.
    pub mcap: McapOptions,
    /// Column map for CSV/Parquet logs.
    pub columns: Option<ColumnMap>,
}

/// The files a log path stands for: a rosbag2 directory's `.mcap` files (see
/// [`ros2::bag_files`]), else the path itself. For recording a run's inputs.
pub fn input_files(path: &Path) -> Result<Vec<PathBuf>, LogError> {
    if path.is_dir() {
        ros2::bag_files(path)
    } else {
        Ok(vec![path.to_path_buf()])
    }
}

/// Reads one log: `.mcap` (JSON or ROS 2 CDR), `.csv`, `.parquet`, or a rosbag2 directory
/// (its `.mcap` files in name order, concatenated).
pub fn read_log(path: &Path, options: &ReadOptions) -> Result<ReadOutcome, LogError> {
    if path.is_dir() {
        let files = ros2::bag_files(path)?;
        let mut out = ReadOutcome::default();
        for f in &files {
            let part = mcap_json::read_mcap(f, &options.mcap)?;
            out.log.state.extend(part.log.state);
            out.log.control.extend(part.log.control);
            out.warnings.extend(part.warnings);
            out.pitwall_header = out.pitwall_header.or(part.pitwall_header);
        }
        return Ok(out);
    }
    let ext = crate::artefact::extension_lower(path);
    match ext.as_str() {
        "mcap" => mcap_json::read_mcap(path, &options.mcap),
        "csv" | "parquet" | "pq" => tabular::read_tabular(path, options.columns.as_ref()),
        _ if !path.exists() => Err(LogError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory"),
        )),
        other => Err(LogError::UnknownFormat {
            path: path.to_path_buf(),
            ext: other.to_string(),
        }),
    }
}

/// The result of ingesting several logs.
#[derive(Debug, Clone, Default)]
pub struct Ingested {
    /// All rows, file after file.
    pub table: LapTable,
    /// All laps, file after file.
    pub summary: Vec<LapSummary>,
    /// Warnings of all files.
    pub warnings: Vec<String>,
    /// The files read.
    pub files: Vec<PathBuf>,
    /// Raw messages read (state + control).
    pub messages: usize,
}

/// Reads and processes every log (in order) onto one lap table.
pub fn ingest<T: TrackGeometry + ?Sized>(
    paths: &[PathBuf],
    track: &T,
    read: &ReadOptions,
    config: &ProcessConfig,
) -> Result<Ingested, LogError> {
    config.validate()?;
    let mut out = Ingested::default();
    for p in paths {
        let r = read_log(p, read)?;
        out.messages += r.log.message_count();
        out.warnings.extend(r.warnings);
        let done = process::process_log(p, r.log, track, config)?;
        out.table.append(done.table);
        out.summary.extend(done.summary);
        out.warnings.extend(done.warnings);
        out.files.push(p.clone());
    }
    Ok(out)
}
