//! The lap table as typed columns ([`LapData`]), read from a polars `DataFrame` by column name
//! so that this module depends only on the column contract of `DESIGN.md`, not on the Rust
//! types of `pitwall ingest`.

use std::path::{Path, PathBuf};

use polars::prelude::*;

use super::ResidualError;

/// Columns a lap table must have, with what they are used for.
pub const REQUIRED_COLUMNS: [(&str, &str); 17] = [
    ("t", "time stamps"),
    ("lap", "lap numbers"),
    ("s", "arc length"),
    ("vx", "state vx"),
    ("vy", "state vy"),
    ("yaw_rate", "state yaw_rate"),
    ("e_psi", "state e_psi"),
    ("e_y", "state e_y"),
    ("steer", "input steer"),
    ("accel_cmd", "input a_x of the model"),
    ("kappa", "track curvature under the car"),
    ("vx_dot", "measured derivative of vx"),
    ("vy_dot", "measured derivative of vy"),
    ("yaw_rate_dot", "measured derivative of yaw_rate"),
    ("e_psi_dot", "measured derivative of e_psi"),
    ("e_y_dot", "measured derivative of e_y"),
    ("s_dot", "measured derivative of s"),
];

/// Names of the state-derivative columns, in state order.
pub const DERIVATIVE_COLUMNS: [&str; 6] = [
    "vx_dot",
    "vy_dot",
    "yaw_rate_dot",
    "e_psi_dot",
    "e_y_dot",
    "s_dot",
];

/// A lap table in typed columns, one entry per row kept.
///
/// Rows with a null or non-finite required value are dropped on construction (counted in
/// `rows_dropped`). States are `[vx, vy, yaw_rate, e_psi, e_y, s_total]`: the arc-length state
/// is the *unwrapped* progress, so differences across the lap line are right.
#[derive(Debug, Clone, Default)]
pub struct LapData {
    /// Where the table came from (for messages).
    pub path: PathBuf,
    /// Time (s).
    pub t_s: Vec<f64>,
    /// Lap number (0 = before the first line crossing).
    pub lap: Vec<i32>,
    /// Whether the lap is complete (true when the table has no `lap_complete`).
    pub lap_complete: Vec<bool>,
    /// Arc length in `[0, L)` (m).
    pub s_m: Vec<f64>,
    /// State `[vx, vy, yaw_rate, e_psi, e_y, s_total]`.
    pub x: Vec<[f64; 6]>,
    /// Measured state derivative (Savitzky–Golay in ingest).
    pub xdot: Vec<[f64; 6]>,
    /// Recorded steering angle (rad).
    pub steer_rad: Vec<f64>,
    /// Longitudinal acceleration command, the model input (m/s^2).
    pub accel_cmd_m_s2: Vec<f64>,
    /// Pedal command (1), when the table has one.
    pub pedal: Option<Vec<f64>>,
    /// Track curvature (1/m).
    pub kappa_1_m: Vec<f64>,
    /// Road grade (rad; 0 when the table has none).
    pub grade_rad: Vec<f64>,
    /// Source log of each row.
    pub source_file: Vec<String>,
    /// Contiguous segment of each row: a new segment starts at a new source file, a time step
    /// that does not increase, or a gap longer than 2.5 median steps.
    pub segment: Vec<u32>,
    /// Whether `s_total` was reconstructed from `s` (the table had no `s_total`).
    pub s_total_reconstructed: bool,
    /// Rows of the table dropped for null or non-finite required values.
    pub rows_dropped: usize,
}

fn f64_column(df: &DataFrame, path: &Path, name: &str) -> Result<Vec<Option<f64>>, ResidualError> {
    let col = df.column(name).map_err(|_| ResidualError::MissingColumn {
        path: path.to_path_buf(),
        column: name.to_string(),
        need: "float".into(),
    })?;
    let wrong = || ResidualError::WrongType {
        path: path.to_path_buf(),
        column: name.to_string(),
        found: col.dtype().to_string(),
        expected: "a number".into(),
    };
    if !col.dtype().is_primitive_numeric() && !col.dtype().is_bool() {
        return Err(wrong());
    }
    let cast = col.cast(&DataType::Float64).map_err(|_| wrong())?;
    let ca = cast.f64().map_err(|_| wrong())?;
    Ok(ca.iter().collect())
}

/// Reads a numeric column, or `None` when absent.
pub(crate) fn optional_f64(
    df: &DataFrame,
    path: &Path,
    name: &str,
) -> Result<Option<Vec<Option<f64>>>, ResidualError> {
    if df.column(name).is_err() {
        return Ok(None);
    }
    f64_column(df, path, name).map(Some)
}

/// Reads a numeric column that must exist; `need` says what for.
pub(crate) fn required_f64(
    df: &DataFrame,
    path: &Path,
    name: &str,
    need: &str,
) -> Result<Vec<Option<f64>>, ResidualError> {
    if df.column(name).is_err() {
        return Err(ResidualError::MissingColumn {
            path: path.to_path_buf(),
            column: name.to_string(),
            need: need.to_string(),
        });
    }
    f64_column(df, path, name)
}

/// Reads a string column, or `None` when absent.
pub(crate) fn optional_str(
    df: &DataFrame,
    path: &Path,
    name: &str,
) -> Result<Option<Vec<String>>, ResidualError> {
    let Ok(col) = df.column(name) else {
        return Ok(None);
    };
    let cast = col
        .cast(&DataType::String)
        .map_err(|_| ResidualError::WrongType {
            path: path.to_path_buf(),
            column: name.to_string(),
            found: col.dtype().to_string(),
            expected: "a string".into(),
        })?;
    let ca = cast.str().map_err(|e| ResidualError::table(path, e))?;
    Ok(Some(
        ca.iter()
            .map(|s| s.unwrap_or_default().to_string())
            .collect(),
    ))
}

/// Reads a boolean column, or `None` when absent.
pub(crate) fn optional_bool(
    df: &DataFrame,
    path: &Path,
    name: &str,
) -> Result<Option<Vec<bool>>, ResidualError> {
    let Ok(col) = df.column(name) else {
        return Ok(None);
    };
    let cast = col
        .cast(&DataType::Boolean)
        .map_err(|_| ResidualError::WrongType {
            path: path.to_path_buf(),
            column: name.to_string(),
            found: col.dtype().to_string(),
            expected: "a boolean".into(),
        })?;
    let ca = cast.bool().map_err(|e| ResidualError::table(path, e))?;
    Ok(Some(ca.iter().map(|b| b.unwrap_or(false)).collect()))
}

/// Median of positive differences (the nominal sample step), or `None` with < 2 values.
pub fn median_step(t: &[f64]) -> Option<f64> {
    let mut d: Vec<f64> = t
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .collect();
    if d.is_empty() {
        return None;
    }
    d.sort_by(f64::total_cmp);
    Some(d[d.len() / 2])
}

impl LapData {
    /// Typed columns of a lap table (`path` names the source in messages).
    pub fn from_dataframe(df: &DataFrame, path: &Path) -> Result<Self, ResidualError> {
        // Check every required column first so that the error names the first missing one.
        for (name, need) in REQUIRED_COLUMNS {
            if df.column(name).is_err() {
                return Err(ResidualError::MissingColumn {
                    path: path.to_path_buf(),
                    column: name.to_string(),
                    need: need.to_string(),
                });
            }
        }
        let req = |name: &str| {
            let need = REQUIRED_COLUMNS
                .iter()
                .find(|(n, _)| *n == name)
                .map_or("", |(_, w)| w);
            required_f64(df, path, name, need)
        };
        let t = req("t")?;
        let lap = req("lap")?;
        let s = req("s")?;
        let states: Vec<Vec<Option<f64>>> = ["vx", "vy", "yaw_rate", "e_psi", "e_y"]
            .iter()
            .map(|n| req(n))
            .collect::<Result<_, _>>()?;
        let derivs: Vec<Vec<Option<f64>>> = DERIVATIVE_COLUMNS
            .iter()
            .map(|n| req(n))
            .collect::<Result<_, _>>()?;
        let steer = req("steer")?;
        let accel = req("accel_cmd")?;
        let kappa = req("kappa")?;
        let grade = optional_f64(df, path, "grade_rad")?;
        let s_total = optional_f64(df, path, "s_total")?;
        let pedal = optional_f64(df, path, "pedal")?;
        let complete = optional_bool(df, path, "lap_complete")?;
        let source = optional_str(df, path, "source_file")?;
        // A pedal column of nulls only (ingest writes null when the log has no pedal) is absent.
        let pedal = pedal.filter(|p| p.iter().any(|v| v.is_some()));

        let n = df.height();
        let fin = |v: Option<f64>| v.filter(|x| x.is_finite());
        let mut out = LapData {
            path: path.to_path_buf(),
            ..Default::default()
        };
        let mut s_total_kept = Vec::new();
        let mut pedal_kept = Vec::new();
        for i in 0..n {
            let row = (|| {
                let mut x = [0.0; 6];
                for (j, c) in states.iter().enumerate() {
                    x[j] = fin(c[i])?;
                }
                let mut xd = [0.0; 6];
                for (j, c) in derivs.iter().enumerate() {
                    xd[j] = fin(c[i])?;
                }
                let st = match &s_total {
                    Some(c) => Some(fin(c[i])?),
                    None => None,
                };
                Some((
                    fin(t[i])?,
                    fin(lap[i])?,
                    fin(s[i])?,
                    x,
                    xd,
                    fin(steer[i])?,
                    fin(accel[i])?,
                    fin(kappa[i])?,
                    st,
                ))
            })();
            let Some((ti, lapi, si, x, xd, st, ax, ka, sti)) = row else {
                out.rows_dropped += 1;
                continue;
            };
            out.t_s.push(ti);
            out.lap.push(lapi as i32);
            out.lap_complete
                .push(complete.as_ref().is_none_or(|c| c[i]));
            out.s_m.push(si);
            out.x.push(x);
            out.xdot.push(xd);
            out.steer_rad.push(st);
            out.accel_cmd_m_s2.push(ax);
            out.kappa_1_m.push(ka);
            out.grade_rad
                .push(grade.as_ref().and_then(|g| fin(g[i])).unwrap_or(0.0));
            out.source_file
                .push(source.as_ref().map_or(String::new(), |s| s[i].clone()));
            s_total_kept.push(sti);
            if let Some(p) = &pedal {
                pedal_kept.push(p[i].filter(|v| v.is_finite()).unwrap_or(f64::NAN));
            }
        }
        if pedal.is_some() {
            out.pedal = Some(pedal_kept);
        }
        out.check_time_order()?;
        out.assign_segments();
        if s_total.is_some() {
            for (x, st) in out.x.iter_mut().zip(&s_total_kept) {
                x[5] = st.expect("checked per row");
            }
        } else {
            out.s_total_reconstructed = true;
            out.unwrap_s();
        }
        Ok(out)
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// Nominal sample step (s): the median time step.
    pub fn sample_step_s(&self) -> Option<f64> {
        median_step(&self.t_s)
    }

    /// Index ranges `[start, end)` of the contiguous segments.
    pub fn segment_ranges(&self) -> Vec<std::ops::Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for i in 1..=self.len() {
            if i == self.len() || self.segment[i] != self.segment[i - 1] {
                if i > start {
                    out.push(start..i);
                }
                start = i;
            }
        }
        out
    }

    /// The road under segment `r` (from its recorded progress, curvature and grade) and
    /// `model`'s signals over it (lagged steer, relaxed slips, lagged load transfer).
    pub fn segment_signals(
        &self,
        model: &crate::vehicle::Model,
        r: std::ops::Range<usize>,
    ) -> (super::SampledRoad, crate::vehicle::signals::SegmentSignals) {
        let s: Vec<f64> = self.x[r.clone()].iter().map(|x| x[5]).collect();
        let road =
            super::SampledRoad::new(&s, &self.kappa_1_m[r.clone()], &self.grade_rad[r.clone()]);
        let sig = crate::vehicle::signals::segment_signals(
            model,
            &self.t_s[r.clone()],
            &self.x[r.clone()],
            &self.steer_rad[r.clone()],
            &self.accel_cmd_m_s2[r],
        );
        (road, sig)
    }

    /// Distinct lap numbers, sorted.
    pub fn laps(&self) -> Vec<i32> {
        let mut l = self.lap.clone();
        l.sort_unstable();
        l.dedup();
        l
    }

    /// Splits rows into contiguous segments (see [`LapData::segment`]).
    pub fn assign_segments(&mut self) {
        let step = self.sample_step_s().unwrap_or(f64::INFINITY);
        let mut seg = 0u32;
        self.segment = Vec::with_capacity(self.len());
        for i in 0..self.len() {
            if i > 0 {
                let dt = self.t_s[i] - self.t_s[i - 1];
                if self.source_file[i] != self.source_file[i - 1] || dt <= 0.0 || dt > 2.5 * step {
                    seg += 1;
                }
            }
            self.segment.push(seg);
        }
    }

    /// Refuses a table whose rows are not in time order within their source file (sorted
    /// backwards, or shuffled). Tables appended to each other go backwards once per block,
    /// and those steps are kept as segment breaks; time-ordered runs shorter than 10 rows on
    /// average mean the rows were reordered, and every derivative and shooting window over
    /// them would be garbage.
    fn check_time_order(&self) -> Result<(), ResidualError> {
        let mut steps = 0usize;
        let mut backward = 0usize;
        let mut first = None;
        for i in 1..self.len() {
            if self.source_file[i] != self.source_file[i - 1] {
                continue;
            }
            steps += 1;
            if self.t_s[i] < self.t_s[i - 1] {
                backward += 1;
                first.get_or_insert(i);
            }
        }
        match first {
            Some(row) if steps + 1 < 10 * (backward + 1) => Err(ResidualError::NotTimeOrdered {
                path: self.path.clone(),
                backward,
                steps,
                row,
            }),
            _ => Ok(()),
        }
    }

    /// Reconstructs unwrapped progress from `s` when the table has no `s_total`: at a drop of
    /// more than half the largest `s` (the lap line), the offset grows by the jump plus the
    /// distance the measured `s_dot` covers in that step, so progress stays continuous.
    fn unwrap_s(&mut self) {
        let s_max = self.s_m.iter().cloned().fold(0.0, f64::max);
        for r in self.segment_ranges() {
            let mut offset = 0.0;
            for i in r.clone() {
                if i > r.start {
                    let ds = self.s_m[i] - self.s_m[i - 1];
                    if ds < -0.5 * s_max {
                        let dt = self.t_s[i] - self.t_s[i - 1];
                        let travelled = 0.5 * (self.xdot[i][5] + self.xdot[i - 1][5]) * dt;
                        offset += self.s_m[i - 1] + travelled - self.s_m[i];
                    }
                }
                self.x[i][5] = self.s_m[i] + offset;
            }
        }
    }

    /// The rows `idx` as a new table (segments recomputed).
    pub fn select(&self, idx: &[usize]) -> Self {
        let pick = |v: &Vec<f64>| idx.iter().map(|&i| v[i]).collect::<Vec<_>>();
        let mut out = LapData {
            path: self.path.clone(),
            t_s: pick(&self.t_s),
            lap: idx.iter().map(|&i| self.lap[i]).collect(),
            lap_complete: idx.iter().map(|&i| self.lap_complete[i]).collect(),
            s_m: pick(&self.s_m),
            x: idx.iter().map(|&i| self.x[i]).collect(),
            xdot: idx.iter().map(|&i| self.xdot[i]).collect(),
            steer_rad: pick(&self.steer_rad),
            accel_cmd_m_s2: pick(&self.accel_cmd_m_s2),
            pedal: self.pedal.as_ref().map(pick),
            kappa_1_m: pick(&self.kappa_1_m),
            grade_rad: pick(&self.grade_rad),
            source_file: idx.iter().map(|&i| self.source_file[i].clone()).collect(),
            segment: Vec::new(),
            s_total_reconstructed: self.s_total_reconstructed,
            rows_dropped: self.rows_dropped,
        };
        // Segment numbers of the parent, made unique where rows were skipped in between.
        let mut seg = 0u32;
        for (k, &i) in idx.iter().enumerate() {
            if k > 0 {
                let j = idx[k - 1];
                if i != j + 1 || self.segment[i] != self.segment[j] {
                    seg += 1;
                }
            }
            out.segment.push(seg);
        }
        out
    }

    /// The table as a polars `DataFrame` with the lap-table column names (tests, synthetic data).
    pub fn to_dataframe(&self) -> Result<DataFrame, ResidualError> {
        let n = self.len();
        let col = |name: &str, v: Vec<f64>| Column::new(name.into(), v);
        let xs = |j: usize| self.x.iter().map(|x| x[j]).collect::<Vec<_>>();
        let ds = |j: usize| self.xdot.iter().map(|x| x[j]).collect::<Vec<_>>();
        let mut cols = vec![
            col("t", self.t_s.clone()),
            Column::new("lap".into(), self.lap.clone()),
            Column::new("lap_complete".into(), self.lap_complete.clone()),
            col("s", self.s_m.clone()),
            col("s_total", xs(5)),
            col("vx", xs(0)),
            col("vy", xs(1)),
            col("yaw_rate", xs(2)),
            col("e_psi", xs(3)),
            col("e_y", xs(4)),
            col("steer", self.steer_rad.clone()),
            col("accel_cmd", self.accel_cmd_m_s2.clone()),
            col("kappa", self.kappa_1_m.clone()),
            col("grade_rad", self.grade_rad.clone()),
        ];
        if let Some(p) = &self.pedal {
            cols.push(col("pedal", p.clone()));
        }
        for (j, name) in DERIVATIVE_COLUMNS.iter().enumerate() {
            cols.push(col(name, ds(j)));
        }
        cols.push(Column::new("source_file".into(), self.source_file.clone()));
        DataFrame::new(n, cols).map_err(|e| ResidualError::table(&self.path, e))
    }
}
