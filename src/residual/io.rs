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
}
