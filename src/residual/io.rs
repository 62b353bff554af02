//! Files: reading lap tables and residual tables (Parquet, with the `pitwall` header in the
//! key-value metadata), writing residual tables atomically.

use std::path::Path;

use polars::prelude::*;

use super::{LapData, ResidualError, ResidualSet};
use crate::artefact::{ArtefactError, Header};

/// Schema of lap tables (written by `pitwall ingest`).
pub const LAPS_SCHEMA: &str = "pitwall.laps";
/// Newest lap-table version this build reads.
pub const LAPS_VERSION: u32 = 1;
/// Schema of residual tables.
pub const RESIDUAL_SCHEMA: &str = "pitwall.residuals";
/// Version of residual tables this build writes and the newest it reads.
pub const RESIDUAL_VERSION: u32 = 1;

/// Reads a Parquet file and its `pitwall` header (if any).
pub fn read_parquet(path: &Path) -> Result<(DataFrame, Option<Header>), ResidualError> {
    let file = std::fs::File::open(path).map_err(|source| ArtefactError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut reader = ParquetReader::new(file);
    let header = {
        let md = reader
            .get_metadata()
            .map_err(|e| ResidualError::table(path, format!("not a readable Parquet file: {e}")))?;
        md.key_value_metadata()
            .as_ref()
            .and_then(|kv| kv.iter().find(|k| k.key == "pitwall"))
            .and_then(|k| k.value.as_ref())
            .map(|v| {
                serde_json::from_str::<Header>(v).map_err(|e| ArtefactError::Format {
                    path: path.to_path_buf(),
                    message: format!("bad pitwall header in the Parquet metadata: {e}"),
                })
            })
            .transpose()?
    };
    let df = reader
        .finish()
        .map_err(|e| ResidualError::table(path, format!("reading Parquet: {e}")))?;
    Ok((df, header))
}

/// Reads a lap table. A table without a pitwall header (built by another tool) is accepted;
/// one with a header must be a `pitwall.laps` table this build reads.
pub fn read_lap_table(path: &Path) -> Result<LapData, ResidualError> {
    let (df, header) = read_parquet(path)?;
    if let Some(h) = header {
        h.check(path, LAPS_SCHEMA, LAPS_VERSION)?;
    }
    LapData::from_dataframe(&df, path)
}

/// What a `LAPS` argument turned out to be.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LapsSource {
    /// A lap table (from `pitwall ingest` or another tool with its columns).
    Table,
    /// A log, ingested on the fly; the ingest warnings are kept.
    Log {
        /// What ingest warned about.
        warnings: Vec<String>,
    },
}

/// Reads `path` as a lap table when it is one, and otherwise ingests it as a log (MCAP,
/// rosbag2 directory, CSV or Parquet log) against `track`, as `pitwall ingest` would, without
/// writing anything: commands that take laps accept either.
///
/// A Parquet file is a lap table when its `pitwall` header says so, or, without a header, when
/// it has the lap-table columns; a `pitwall.log` header (the simulator's Parquet logs) or a
/// headerless file without them is a log.
pub fn read_laps_or_log<T: crate::log::TrackGeometry + ?Sized>(
    path: &Path,
    track: &T,
    read: &crate::log::ReadOptions,
    config: &crate::log::ProcessConfig,
) -> Result<(LapData, LapsSource), ResidualError> {
    let ext = crate::artefact::extension_lower(path);
    // A `pitwall.log` header is known from the metadata alone: such a file is read once, by
    // ingest, not loaded here first.
    let is_pitwall_log = || {
        crate::log::table::read_kv_header(path)
            .ok()
            .flatten()
            .and_then(|h| serde_json::from_str::<Header>(&h).ok())
            .is_some_and(|h| h.schema == crate::log::write::LOG_SCHEMA)
    };
    // The lap-table column a headerless Parquet file lacks, for the error if it is no log
    // either.
    let mut not_table = None;
    if path.is_file() && matches!(ext.as_str(), "parquet" | "pq") && !is_pitwall_log() {
        let (df, header) = read_parquet(path)?;
        match header {
            Some(h) => {
                h.check(path, LAPS_SCHEMA, LAPS_VERSION)?;
                return Ok((LapData::from_dataframe(&df, path)?, LapsSource::Table));
            }
            None => match LapData::from_dataframe(&df, path) {
                Ok(d) => return Ok((d, LapsSource::Table)),
                Err(ResidualError::MissingColumn { column, .. }) => not_table = Some(column),
                Err(e) => return Err(e),
            },
        }
    }
    let ingested = match (
        crate::log::ingest(&[path.to_path_buf()], track, read, config),
        not_table,
    ) {
        (Ok(i), _) => i,
        (Err(e), Some(column)) => {
            // The log reader's message starts with the path too; name the file once.
            let log = e.to_string();
            let log = match log.strip_prefix(&format!("{}: ", path.display())) {
                Some(rest) => rest.to_owned(),
                None => log,
            };
            return Err(ResidualError::NotLapsOrLog {
                path: path.to_path_buf(),
                column,
                log,
            });
        }
        (Err(e), None) => return Err(e.into()),
    };
    let df = ingested
        .table
        .to_dataframe()
        .map_err(|e| ResidualError::table(path, e))?;
    let data = LapData::from_dataframe(&df, path)?;
    Ok((
        data,
        LapsSource::Log {
            warnings: ingested.warnings,
        },
    ))
}

/// Reads a residual table as a `DataFrame`, checking its header.
pub fn read_residual_table(path: &Path) -> Result<(DataFrame, Header), ResidualError> {
    let (df, header) = read_parquet(path)?;
    let header = header.ok_or_else(|| ArtefactError::NoHeader {
        path: path.to_path_buf(),
        what: "no `pitwall` key in the Parquet metadata; make it with `pitwall residuals`".into(),
    })?;
    header.check(path, RESIDUAL_SCHEMA, RESIDUAL_VERSION)?;
    Ok((df, header))
}

/// Writes a `DataFrame` as Parquet with `header` in the metadata, atomically.
pub fn write_parquet(
    path: &Path,
    df: &mut DataFrame,
    header: &Header,
) -> Result<(), ResidualError> {
    let kv = KeyValueMetadata::from_static(vec![("pitwall".to_string(), header.to_json())]);
    crate::artefact::write_atomic(path, |f| {
        ParquetWriter::new(f)
            .with_key_value_metadata(Some(kv))
            .finish(df)
            .map(|_| ())
            .map_err(std::io::Error::other)
    })?;
    Ok(())
}

/// Writes a residual table (schema `pitwall.residuals`).
pub fn write_residual_table(
    path: &Path,
    set: &ResidualSet,
    header: &Header,
) -> Result<(), ResidualError> {
    let mut df = set.to_dataframe()?;
    write_parquet(path, &mut df, header)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn residual_table_round_trip_keeps_header_and_columns() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.parquet");
        let mut set = ResidualSet {
            t_s: vec![0.0, 0.05],
            lap: vec![1, 1],
            lap_complete: vec![true, true],
            s_m: vec![1.0, 2.0],
            s_total_m: vec![1.0, 2.0],
            source_file: vec!["a".into(), "a".into()],
            columns: vec![("vx".into(), vec![20.0, 21.0])],
            ..Default::default()
        };
        for j in 0..6 {
            set.plan[j] = vec![j as f64, -(j as f64)];
            set.mpc[j] = vec![0.1 * j as f64, 0.0];
        }
        let h = Header::new(RESIDUAL_SCHEMA, RESIDUAL_VERSION);
        write_residual_table(&p, &set, &h).unwrap();
        let (df, h2) = read_residual_table(&p).unwrap();
        assert_eq!(h2, h);
        let col = df.column("plan_dyaw_rate").unwrap().f64().unwrap();
        assert_eq!(col.get(0), Some(2.0));
        assert_eq!(col.get(1), Some(-2.0));
        assert!(df.column("mpc_ds").is_ok());
        // A residual table is not a lap table.
        let e = read_lap_table(&p).unwrap_err();
        assert!(e.to_string().contains("pitwall.laps"), "{e}");
    }

    /// A log (MCAP and the simulator's Parquet) reads as the same rows as the lap table
    /// `pitwall ingest` makes of it; a lap table reads as a table; other pitwall artefacts and
    /// unknown files are refused with the file named.
    #[test]
    fn a_log_reads_as_the_lap_table_ingest_makes_of_it() {
        use crate::log::{self, ProcessConfig, ReadOptions, table};
        use crate::sim::{BaselineConfig, EffectsConfig, io as sio, run_baseline};
        let track = crate::track::Track::builtin_default();
        let v = crate::vehicle::VehicleParams::builtin_default();
        let mut cfg = BaselineConfig::default();
        cfg.run.max_time_s = Some(20.0);
        let run = run_baseline(&track, &v, &EffectsConfig::off(), &cfg, &mut |_, _| {}).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let h = Header::new(sio::LOG_SCHEMA, sio::LOG_VERSION);
        let (mcap, pq) = (dir.path().join("run.mcap"), dir.path().join("run.parquet"));
        sio::write_recording(&mcap, &run.recording, &h).unwrap();
        sio::write_recording(&pq, &run.recording, &h).unwrap();
        let read = ReadOptions::default();
        // 20 s is not a lap: partial laps are kept, as `--allow-partial` does.
        let process = ProcessConfig {
            allow_partial: true,
            ..Default::default()
        };
        // The lap table `pitwall ingest` writes of the MCAP.
        let ing = log::ingest(std::slice::from_ref(&mcap), &track, &read, &process).unwrap();
        let laps = dir.path().join("laps.parquet");
        ing.table
            .write_parquet(
                &laps,
                &Header::new(table::LAPS_SCHEMA, table::TABLE_VERSION),
            )
            .unwrap();
        let (want, src) = read_laps_or_log(&laps, &track, &read, &process).unwrap();
        assert_eq!(src, LapsSource::Table);
        assert!(want.t_s.len() > 300, "{} rows", want.t_s.len());
        // Another tool's lap table (the columns, no header) is a table too.
        let bare = dir.path().join("bare.parquet");
        let mut df = ing.table.to_dataframe().unwrap();
        ParquetWriter::new(std::fs::File::create(&bare).unwrap())
            .finish(&mut df)
            .unwrap();
        let (got, src) = read_laps_or_log(&bare, &track, &read, &process).unwrap();
        assert_eq!((src, &got.x), (LapsSource::Table, &want.x));
        // Without a column both need, it is neither, and the error says so for both readers.
        let partial = dir.path().join("partial.parquet");
        let mut df = df.drop("vx").unwrap();
        ParquetWriter::new(std::fs::File::create(&partial).unwrap())
            .finish(&mut df)
            .unwrap();
        let e = read_laps_or_log(&partial, &track, &read, &process).unwrap_err();
        let msg = e.to_string();
        assert!(
            matches!(&e, ResidualError::NotLapsOrLog { column, .. } if column == "vx")
                && msg.matches("partial.parquet").count() == 1
                && msg.contains("lap table")
                && msg.contains("vx"),
            "{msg}"
        );
        for p in [&mcap, &pq] {
            let (got, src) = read_laps_or_log(p, &track, &read, &process).unwrap();
            assert!(matches!(src, LapsSource::Log { .. }), "{}", p.display());
            assert_eq!(got.t_s, want.t_s, "{}", p.display());
            assert_eq!(got.x, want.x, "{}", p.display());
            assert_eq!(got.xdot, want.xdot, "{}", p.display());
            assert_eq!(got.steer_rad, want.steer_rad, "{}", p.display());
            assert_eq!(got.kappa_1_m, want.kappa_1_m, "{}", p.display());
        }
        // Without `allow_partial` the ingest error comes through, naming the log.
        let e = read_laps_or_log(&mcap, &track, &read, &ProcessConfig::default()).unwrap_err();
        assert!(e.to_string().contains("run.mcap"), "{e}");
        // A residual table is neither: its schema is named.
        let mut set = ResidualSet {
            t_s: vec![0.0],
            lap: vec![1],
            lap_complete: vec![true],
            s_m: vec![1.0],
            s_total_m: vec![1.0],
            source_file: vec!["a".into()],
            ..Default::default()
        };
        for j in 0..6 {
            set.plan[j] = vec![0.0];
            set.mpc[j] = vec![0.0];
        }
        let r = dir.path().join("r.parquet");
        write_residual_table(&r, &set, &Header::new(RESIDUAL_SCHEMA, RESIDUAL_VERSION)).unwrap();
        let e = read_laps_or_log(&r, &track, &read, &process).unwrap_err();
        assert!(
            e.to_string().contains("pitwall.residuals") && e.to_string().contains("r.parquet"),
            "{e}"
        );
        let txt = dir.path().join("notes.txt");
        std::fs::write(&txt, "hello").unwrap();
        let e = read_laps_or_log(&txt, &track, &read, &process).unwrap_err();
        assert!(e.to_string().contains("notes.txt"), "{e}");
    }
}
