//! The lap table (`pitwall.laps` v1) and its per-lap summary (`pitwall.lap_summary` v1):
//! typed columns in memory, Parquet on disk with the pitwall header as the key-value
//! metadata `pitwall`. Column names and units are listed in the `log` module docs.

use std::path::{Path, PathBuf};

use polars::prelude::*;

use crate::artefact::{self, ArtefactError, Header};

use super::LogError;
use super::raw::ExtraColumn;

/// Schema name of the lap table.
pub const LAPS_SCHEMA: &str = "pitwall.laps";
/// Schema name of the per-lap summary table.
pub const SUMMARY_SCHEMA: &str = "pitwall.lap_summary";
/// Version written (and the newest read) of both tables.
pub const TABLE_VERSION: u32 = 1;

/// The f64 columns of the lap table, in file order (see the `log` module docs).
pub const F64_COLUMNS: [&str; 9] = [
    "t",
    "x",
    "y",
    "psi",
    "vx",
    "vy",
    "yaw_rate",
    "steer",
    "accel_cmd",
];
/// Optional f64 columns (null when the log lacks them).
pub const OPTIONAL_COLUMNS: [&str; 3] = ["pedal", "ax", "ay"];
/// Track and derivative columns (f64), after `lap, lap_complete, lap_time_s`.
pub const TRACK_COLUMNS: [&str; 13] = [
    "s",
    "s_total",
    "e_y",
    "e_psi",
    "kappa",
    "grade_rad",
    "bank_rad",
    "vx_dot",
    "vy_dot",
    "yaw_rate_dot",
    "e_psi_dot",
    "e_y_dot",
    "s_dot",
];

/// One row per resampled sample; all files of one ingest run, one after the other.
#[derive(Debug, Clone, Default, PartialEq)]
#[allow(missing_docs)] // each column is documented in the `log` module docs
pub struct LapTable {
    pub t: Vec<f64>,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub psi: Vec<f64>,
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    pub yaw_rate: Vec<f64>,
    pub steer: Vec<f64>,
    pub accel_cmd: Vec<f64>,
    pub pedal: Vec<Option<f64>>,
    pub ax: Vec<Option<f64>>,
    pub ay: Vec<Option<f64>>,
    pub lap: Vec<i32>,
    pub lap_complete: Vec<bool>,
    pub lap_time_s: Vec<f64>,
    pub s: Vec<f64>,
    pub s_total: Vec<f64>,
    pub e_y: Vec<f64>,
    pub e_psi: Vec<f64>,
    pub kappa: Vec<f64>,
    pub grade_rad: Vec<f64>,
    pub bank_rad: Vec<f64>,
    pub vx_dot: Vec<f64>,
    pub vy_dot: Vec<f64>,
    pub yaw_rate_dot: Vec<f64>,
    pub e_psi_dot: Vec<f64>,
    pub e_y_dot: Vec<f64>,
    pub s_dot: Vec<f64>,
    pub source_file: Vec<String>,
    /// Columns passed through from tabular logs (NaN where a file lacks them).
    pub extra: Vec<ExtraColumn>,
}

/// One row per lap (per source file).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LapSummary {
    /// Lap number (0 = before the first crossing).
    pub lap: i32,
    /// Started and ended at a start-line crossing.
    pub lap_complete: bool,
    /// Lap start (s, lap-table time).
    pub t_start_s: f64,
    /// Lap time (s); for a partial lap, the time covered.
    pub lap_time_s: f64,
    /// Distance driven, the x/y path length (m).
    pub distance_m: f64,
    /// Progress along the centre line (m); the track length for a complete lap.
    pub progress_m: f64,
    /// Largest speed `sqrt(vx^2 + vy^2)` (m/s).
    pub max_speed_m_s: f64,
    /// Largest `|vy_dot + vx yaw_rate|` (m/s^2).
    pub max_abs_ay_m_s2: f64,
    /// Rows of the lap table in this lap.
    pub samples: i64,
    /// The log file.
    pub source_file: String,
}

/// The key-value metadata `pitwall` = header JSON.
pub fn kv_metadata(header: &Header) -> KeyValueMetadata {
    KeyValueMetadata::from_static(vec![("pitwall".to_string(), header.to_json())])
}

/// The `pitwall` key of a Parquet file's metadata, if present.
pub fn read_kv_header(path: &Path) -> Result<Option<String>, LogError> {
    let file = std::fs::File::open(path).map_err(|e| LogError::io(path, e))?;
    let mut reader = ParquetReader::new(file);
    let meta = reader
        .get_metadata()
        .map_err(|e| LogError::table(path, e))?;
    Ok(meta
        .key_value_metadata()
        .as_ref()
        .and_then(|kv| kv.iter().find(|k| k.key == "pitwall"))
        .and_then(|k| k.value.clone()))
}

impl LapTable {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// True when there are no rows.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Appends `other`'s rows; extra columns missing on one side are filled with NaN.
    pub fn append(&mut self, mut other: LapTable) {
        let (n0, n1) = (self.len(), other.len());
        for c in &mut other.extra {
            if !self.extra.iter().any(|e| e.name == c.name) {
                self.extra.push(ExtraColumn {
                    name: c.name.clone(),
                    values: vec![f64::NAN; n0],
                });
            }
        }
        for e in &mut self.extra {
            match other.extra.iter_mut().find(|c| c.name == e.name) {
                Some(c) => e.values.append(&mut c.values),
                None => e.values.extend(std::iter::repeat_n(f64::NAN, n1)),
            }
        }
        macro_rules! app {
            ($($f:ident),*) => { $( self.$f.append(&mut other.$f); )* };
        }
        app!(
            t,
            x,
            y,
            psi,
            vx,
            vy,
            yaw_rate,
            steer,
            accel_cmd,
            pedal,
            ax,
            ay,
            lap,
            lap_complete,
            lap_time_s,
            s,
            s_total,
            e_y,
            e_psi,
            kappa,
            grade_rad,
            bank_rad,
            vx_dot,
            vy_dot,
            yaw_rate_dot,
            e_psi_dot,
            e_y_dot,
            s_dot,
            source_file
        );
    }

    fn f64_cols(&self) -> [(&'static str, &Vec<f64>); 9] {
        [
            ("t", &self.t),
            ("x", &self.x),
            ("y", &self.y),
            ("psi", &self.psi),
            ("vx", &self.vx),
            ("vy", &self.vy),
            ("yaw_rate", &self.yaw_rate),
            ("steer", &self.steer),
            ("accel_cmd", &self.accel_cmd),
        ]
    }

    fn track_cols(&self) -> [(&'static str, &Vec<f64>); 13] {
        [
            ("s", &self.s),
            ("s_total", &self.s_total),
            ("e_y", &self.e_y),
            ("e_psi", &self.e_psi),
            ("kappa", &self.kappa),
            ("grade_rad", &self.grade_rad),
            ("bank_rad", &self.bank_rad),
            ("vx_dot", &self.vx_dot),
            ("vy_dot", &self.vy_dot),
            ("yaw_rate_dot", &self.yaw_rate_dot),
            ("e_psi_dot", &self.e_psi_dot),
            ("e_y_dot", &self.e_y_dot),
            ("s_dot", &self.s_dot),
        ]
    }

    /// The names of the lap table's own columns (an extra column may not take one), read off
    /// [`LapTable::to_dataframe`] so that the two cannot drift apart.
    pub fn core_column_names() -> Vec<String> {
        LapTable::default()
            .to_dataframe()
            .map(|df| {
                df.get_column_names()
                    .iter()
                    .map(|c| c.to_string())
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The table as a polars DataFrame (column order as in the `log` module docs).
    pub fn to_dataframe(&self) -> PolarsResult<DataFrame> {
        let mut cols: Vec<Column> = Vec::new();
        for (name, v) in self.f64_cols() {
            cols.push(Column::new(name.into(), v.as_slice()));
        }
        for (name, v) in [("pedal", &self.pedal), ("ax", &self.ax), ("ay", &self.ay)] {
            cols.push(Column::new(name.into(), v.as_slice()));
        }
        cols.push(Column::new("lap".into(), self.lap.as_slice()));
        cols.push(Column::new(
            "lap_complete".into(),
            self.lap_complete.as_slice(),
        ));
        cols.push(Column::new("lap_time_s".into(), self.lap_time_s.as_slice()));
        for (name, v) in self.track_cols() {
            cols.push(Column::new(name.into(), v.as_slice()));
        }
        cols.push(Column::new(
            "source_file".into(),
            self.source_file.as_slice(),
        ));
        for e in &self.extra {
            // NaN -> null, so that pandas/DuckDB see missing values.
            let v: Vec<Option<f64>> = e
                .values
                .iter()
                .map(|x| x.is_finite().then_some(*x))
                .collect();
            cols.push(Column::new(e.name.as_str().into(), v));
        }
        DataFrame::new(self.len(), cols)
    }

    /// Reads a lap table back from a DataFrame with the documented columns.
    pub fn from_dataframe(df: &DataFrame, path: &Path) -> Result<Self, LogError> {
        let missing = |name: &str| LogError::MissingColumn {
            path: path.to_path_buf(),
            signal: name.to_string(),
            column: name.to_string(),
            found: df
                .get_column_names()
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            fix: "pass a lap table written by `pitwall ingest`".into(),
        };
        let f64col = |name: &str| -> Result<Vec<Option<f64>>, LogError> {
            let c = df.column(name).map_err(|_| missing(name))?;
            let c = c
                .cast(&DataType::Float64)
                .map_err(|e| LogError::table(path, e))?;
            Ok(c.f64()
                .map_err(|e| LogError::table(path, e))?
                .iter()
                .collect())
        };
        let req = |name: &str| -> Result<Vec<f64>, LogError> {
            Ok(f64col(name)?
                .into_iter()
                .map(|v| v.unwrap_or(f64::NAN))
                .collect())
        };
        let mut t = LapTable {
            t: req("t")?,
            x: req("x")?,
            y: req("y")?,
            psi: req("psi")?,
            vx: req("vx")?,
            vy: req("vy")?,
            yaw_rate: req("yaw_rate")?,
            steer: req("steer")?,
            accel_cmd: req("accel_cmd")?,
            pedal: f64col("pedal")?,
            ax: f64col("ax")?,
            ay: f64col("ay")?,
            lap_time_s: req("lap_time_s")?,
            s: req("s")?,
            s_total: req("s_total")?,
            e_y: req("e_y")?,
            e_psi: req("e_psi")?,
            kappa: req("kappa")?,
            grade_rad: req("grade_rad")?,
            bank_rad: req("bank_rad")?,
            vx_dot: req("vx_dot")?,
            vy_dot: req("vy_dot")?,
            yaw_rate_dot: req("yaw_rate_dot")?,
            e_psi_dot: req("e_psi_dot")?,
            e_y_dot: req("e_y_dot")?,
            s_dot: req("s_dot")?,
            ..Default::default()
        };
        let lap = df.column("lap").map_err(|_| missing("lap"))?;
        let lap = lap
            .cast(&DataType::Int32)
            .map_err(|e| LogError::table(path, e))?;
        t.lap = lap
            .i32()
            .map_err(|e| LogError::table(path, e))?
            .iter()
            .map(|v| v.unwrap_or(-1))
            .collect();
        let lc = df
            .column("lap_complete")
            .map_err(|_| missing("lap_complete"))?;
        t.lap_complete = lc
            .bool()
            .map_err(|e| LogError::table(path, e))?
            .iter()
            .map(|v| v.unwrap_or(false))
            .collect();
        let sf = df
            .column("source_file")
            .map_err(|_| missing("source_file"))?;
        t.source_file = sf
            .str()
            .map_err(|e| LogError::table(path, e))?
            .iter()
            .map(|v| v.unwrap_or("").to_string())
            .collect();
        let known: Vec<&str> = F64_COLUMNS
            .iter()
            .chain(&OPTIONAL_COLUMNS)
            .chain(&TRACK_COLUMNS)
            .chain(&["lap", "lap_complete", "lap_time_s", "source_file"])
            .copied()
            .collect();
        for name in df.get_column_names().iter().map(|s| s.as_str()) {
            if !known.contains(&name)
                && let Ok(v) = f64col(name)
            {
                t.extra.push(ExtraColumn {
                    name: name.to_string(),
                    values: v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect(),
                });
            }
        }
        Ok(t)
    }

    /// Writes the table as Parquet with `header` (schema `pitwall.laps`), atomically.
    pub fn write_parquet(&self, path: &Path, header: &Header) -> Result<(), LogError> {
        let mut df = self.to_dataframe().map_err(|e| LogError::table(path, e))?;
        write_df(path, &mut df, header)
    }

    /// Reads a lap table, checking its header (schema `pitwall.laps`, version <= 1).
    pub fn read_parquet(path: &Path) -> Result<(Header, Self), LogError> {
        let header = read_checked_header(path, LAPS_SCHEMA)?;
        let df = read_df(path)?;
        Ok((header, Self::from_dataframe(&df, path)?))
    }
}

/// The summary rows as a DataFrame.
pub fn summary_dataframe(rows: &[LapSummary]) -> PolarsResult<DataFrame> {
    let col_f = |name: &str, f: fn(&LapSummary) -> f64| {
        Column::new(name.into(), rows.iter().map(f).collect::<Vec<_>>())
    };
    DataFrame::new(
        rows.len(),
        vec![
            Column::new("lap".into(), rows.iter().map(|r| r.lap).collect::<Vec<_>>()),
            Column::new(
                "lap_complete".into(),
                rows.iter().map(|r| r.lap_complete).collect::<Vec<_>>(),
            ),
            col_f("t_start_s", |r| r.t_start_s),
            col_f("lap_time_s", |r| r.lap_time_s),
            col_f("distance_m", |r| r.distance_m),
            col_f("max_speed_m_s", |r| r.max_speed_m_s),
            col_f("max_abs_ay_m_s2", |r| r.max_abs_ay_m_s2),
            Column::new(
                "samples".into(),
                rows.iter().map(|r| r.samples).collect::<Vec<_>>(),
            ),
            Column::new(
                "source_file".into(),
                rows.iter()
                    .map(|r| r.source_file.as_str())
                    .collect::<Vec<_>>(),
            ),
            col_f("progress_m", |r| r.progress_m),
        ],
    )
}

/// Writes the summary as Parquet with `header` (schema `pitwall.lap_summary`), atomically.
pub fn write_summary(path: &Path, rows: &[LapSummary], header: &Header) -> Result<(), LogError> {
    let mut df = summary_dataframe(rows).map_err(|e| LogError::table(path, e))?;
    write_df(path, &mut df, header)
}

/// Reads a per-lap summary, checking its header.
pub fn read_summary(path: &Path) -> Result<(Header, Vec<LapSummary>), LogError> {
    let header = read_checked_header(path, SUMMARY_SCHEMA)?;
    let df = read_df(path)?;
    let get = |name: &str| -> Result<Column, LogError> {
        df.column(name)
            .cloned()
            .map_err(|_| LogError::MissingColumn {
                path: path.to_path_buf(),
                signal: name.into(),
                column: name.into(),
                found: df
                    .get_column_names()
                    .iter()
                    .map(|s| s.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                fix: "pass a summary written by `pitwall ingest`".into(),
            })
    };
    let f = |name: &str| -> Result<Vec<f64>, LogError> {
        let c = get(name)?
            .cast(&DataType::Float64)
            .map_err(|e| LogError::table(path, e))?;
        Ok(c.f64()
            .map_err(|e| LogError::table(path, e))?
            .iter()
            .map(|v| v.unwrap_or(f64::NAN))
            .collect())
    };
    let lap: Vec<i32> = get("lap")?
        .cast(&DataType::Int32)
        .map_err(|e| LogError::table(path, e))?
        .i32()
        .map_err(|e| LogError::table(path, e))?
        .iter()
        .map(|v| v.unwrap_or(-1))
        .collect();
    let complete: Vec<bool> = get("lap_complete")?
        .bool()
        .map_err(|e| LogError::table(path, e))?
        .iter()
        .map(|v| v.unwrap_or(false))
        .collect();
    let samples: Vec<i64> = get("samples")?
        .cast(&DataType::Int64)
        .map_err(|e| LogError::table(path, e))?
        .i64()
        .map_err(|e| LogError::table(path, e))?
        .iter()
        .map(|v| v.unwrap_or(0))
        .collect();
    let source: Vec<String> = get("source_file")?
        .str()
        .map_err(|e| LogError::table(path, e))?
        .iter()
        .map(|v| v.unwrap_or("").to_string())
        .collect();
    let (t0, lt, dist, prog, vmax, aymax) = (
        f("t_start_s")?,
        f("lap_time_s")?,
        f("distance_m")?,
        f("progress_m")?,
        f("max_speed_m_s")?,
        f("max_abs_ay_m_s2")?,
    );
    let rows = (0..lap.len())
        .map(|i| LapSummary {
            lap: lap[i],
            lap_complete: complete[i],
            t_start_s: t0[i],
            lap_time_s: lt[i],
            distance_m: dist[i],
            progress_m: prog[i],
            max_speed_m_s: vmax[i],
            max_abs_ay_m_s2: aymax[i],
            samples: samples[i],
            source_file: source[i].clone(),
        })
        .collect();
    Ok((header, rows))
}

/// The summary path for a lap table path: `laps.parquet` -> `laps.laps.parquet`.
pub fn summary_path(out: &Path) -> PathBuf {
    let stem = match out.extension() {
        Some(e) if e.eq_ignore_ascii_case("parquet") => out.with_extension(""),
        _ => out.to_path_buf(),
    };
    let mut name = stem
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".laps.parquet");
    stem.with_file_name(name)
}

fn write_df(path: &Path, df: &mut DataFrame, header: &Header) -> Result<(), LogError> {
    artefact::write_atomic(path, |f| {
        ParquetWriter::new(&mut *f)
            .with_key_value_metadata(Some(kv_metadata(header)))
            .finish(df)
            .map(|_| ())
            .map_err(|e| std::io::Error::other(e.to_string()))
    })?;
    Ok(())
}

fn read_df(path: &Path) -> Result<DataFrame, LogError> {
    let file = std::fs::File::open(path).map_err(|e| LogError::io(path, e))?;
    ParquetReader::new(file)
        .finish()
        .map_err(|e| LogError::table(path, e))
}

fn read_checked_header(path: &Path, schema: &str) -> Result<Header, LogError> {
    let text = read_kv_header(path)?.ok_or_else(|| ArtefactError::NoHeader {
        path: path.to_path_buf(),
        what: "no `pitwall` key in the Parquet metadata".into(),
    })?;
    let header: Header = serde_json::from_str(&text).map_err(|e| ArtefactError::Format {
        path: path.to_path_buf(),
        message: format!("bad pitwall header: {e}"),
    })?;
    header.check(path, schema, TABLE_VERSION)?;
    Ok(header)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(n: usize, file: &str) -> LapTable {
        let v = |k: f64| (0..n).map(|i| k + i as f64).collect::<Vec<_>>();
        LapTable {
            t: v(0.0),
            x: v(1.0),
            y: v(2.0),
            psi: v(3.0),
            vx: v(4.0),
            vy: v(5.0),
            yaw_rate: v(6.0),
            steer: v(7.0),
            accel_cmd: v(8.0),
            pedal: vec![None; n],
            ax: (0..n).map(|i| Some(i as f64)).collect(),
            ay: vec![None; n],
            lap: (0..n as i32).collect(),
            lap_complete: (0..n).map(|i| i % 2 == 0).collect(),
            lap_time_s: v(9.0),
            s: v(10.0),
            s_total: v(11.0),
            e_y: v(12.0),
            e_psi: v(13.0),
            kappa: v(14.0),
            grade_rad: v(15.0),
            bank_rad: v(16.0),
            vx_dot: v(17.0),
            vy_dot: v(18.0),
            yaw_rate_dot: v(19.0),
            e_psi_dot: v(20.0),
            e_y_dot: v(21.0),
            s_dot: v(22.0),
            source_file: vec![file.to_string(); n],
            extra: vec![ExtraColumn {
                name: "wheel_fl_m_s".into(),
                values: v(0.5),
            }],
        }
    }

    #[test]
    fn lap_table_round_trips_through_parquet_with_its_header() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("laps.parquet");
        let mut t = table(5, "a.mcap");
        let mut b = table(3, "b.csv");
        b.extra.clear();
        t.append(b);
        assert!(t.extra[0].values[5].is_nan());
        let h = Header::new(LAPS_SCHEMA, TABLE_VERSION);
        t.write_parquet(&p, &h).unwrap();
        let (h2, back) = LapTable::read_parquet(&p).unwrap();
        assert_eq!(h2, h);
        assert_eq!(back.len(), 8);
        assert_eq!(back.t, t.t);
        assert_eq!(back.ax, t.ax);
        assert_eq!(back.lap, t.lap);
        assert_eq!(back.source_file, t.source_file);
        assert_eq!(back.extra[0].values[..5], t.extra[0].values[..5]);
        // A summary file is not a lap table.
        let sp = summary_path(&p);
        assert_eq!(sp.file_name().unwrap(), "laps.laps.parquet");
        write_summary(&sp, &[], &Header::new(SUMMARY_SCHEMA, 1)).unwrap();
        let e = LapTable::read_parquet(&sp).unwrap_err();
        assert!(e.to_string().contains("expected `pitwall.laps`"), "{e}");
    }
}
