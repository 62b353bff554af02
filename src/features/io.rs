//! From a residual table (`DataFrame`) to the analysis input, and the report files.

use std::path::Path;

use polars::prelude::*;

use super::{FeatureError, FeatureInput};
use crate::residual::RESIDUAL_NAMES;

/// The paper's candidates as residual-table columns: the pedal and its rate when the table has
/// a pedal (the paper's `a_p`), else the acceleration command and its rate.
pub fn default_candidates(df: &DataFrame) -> Vec<String> {
    let pedal = df.column("pedal").is_ok() && df.column("pedal_rate").is_ok();
    let (a, ar) = if pedal {
        ("pedal", "pedal_rate")
    } else {
        ("accel_cmd", "accel_cmd_rate")
    };
    ["vx", "vy", "yaw_rate", "steer", a, "steer_rate", ar]
        .iter()
        .map(|s| s.to_string())
        .collect()
}

fn column_f64(
    df: &DataFrame,
    path: &Path,
    name: &str,
    need: &str,
) -> Result<Vec<f64>, FeatureError> {
    let col = df.column(name).map_err(|_| FeatureError::MissingColumn {
        path: path.to_path_buf(),
        column: name.into(),
        need: need.into(),
    })?;
    let c = col
        .cast(&DataType::Float64)
        .map_err(|e| crate::residual::ResidualError::table(path, e))?;
    let ca = c
        .f64()
        .map_err(|e| crate::residual::ResidualError::table(path, e))?;
    Ok(ca.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

/// The analysis input of `target` (`plan` or `mpc`) and `candidates`; rows with any
/// non-finite value are dropped (their count is returned).
pub fn input_from_dataframe(
    df: &DataFrame,
    path: &Path,
    target: &str,
    candidates: &[String],
) -> Result<(FeatureInput, usize), FeatureError> {
    let lap = column_f64(
        df,
        path,
        "lap",
        "the lap of each row; make the table with `pitwall residuals`",
    )?;
    let cands: Vec<(String, Vec<f64>)> = candidates
        .iter()
        .map(|c| {
            column_f64(
                df,
                path,
                c,
                "a candidate feature; the residual table of `pitwall residuals` has vx, vy, \
                 yaw_rate, steer, accel_cmd, steer_rate, accel_cmd_rate (pedal, pedal_rate with a pedal)",
            )
            .map(|v| (c.clone(), v))
        })
        .collect::<Result<_, _>>()?;
    let targets: Vec<(String, Vec<f64>)> = RESIDUAL_NAMES
        .iter()
        .map(|r| {
            let name = format!("{target}_{r}");
            column_f64(
                df,
                path,
                &name,
                &format!("the {target} residual; make the table with `pitwall residuals`"),
            )
            .map(|v| (r.to_string(), v))
        })
        .collect::<Result<_, _>>()?;
    let n = lap.len();
    let keep: Vec<usize> = (0..n)
        .filter(|&i| {
            lap[i].is_finite()
                && cands.iter().all(|(_, v)| v[i].is_finite())
                && targets.iter().all(|(_, v)| v[i].is_finite())
        })
        .collect();
    let pick = |v: &Vec<f64>| keep.iter().map(|&i| v[i]).collect::<Vec<_>>();
    let input = FeatureInput {
        lap: keep.iter().map(|&i| lap[i] as i32).collect(),
        candidates: cands.iter().map(|(c, v)| (c.clone(), pick(v))).collect(),
        targets: targets.iter().map(|(c, v)| (c.clone(), pick(v))).collect(),
    };
    Ok((input, n - keep.len()))
}
