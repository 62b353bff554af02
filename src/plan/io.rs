//! The plan table as Parquet (schema `pitwall.plan`, version 1); the only file-touching part of
//! `plan`.
//!
//! Columns (f64, one row per stage): `s, x, y, psi, e_y, e_psi, vx, vy, yaw_rate, steer, a_x,
//! t, kappa, dt, mu_dvy, mu_dyaw_rate` (units as in [`super::Plan`]; `a_x` is the
//! longitudinal input, `mu_*` the compensation held constant in the solve). Key-value
//! metadata: `pitwall` (the artefact header JSON), `pitwall.plan.summary` (the
//! [`super::PlanSummary`] JSON: lap time, status, iterations, constraint violation, KKT
//! residual, solve seconds) and `pitwall.plan.log` (the solver's iteration log, JSON).

use std::path::Path;

use polars::prelude::*;

use super::{Plan, PlanError, PlanSummary};
use crate::artefact::{self, ArtefactError, Header};

/// Schema name of plan files.
pub const PLAN_SCHEMA: &str = "pitwall.plan";
/// Newest schema version this build reads and writes.
pub const PLAN_VERSION: u32 = 1;
/// Metadata key of the summary.
pub const SUMMARY_KEY: &str = "pitwall.plan.summary";
/// Metadata key of the iteration log.
pub const LOG_KEY: &str = "pitwall.plan.log";

fn columns(p: &Plan) -> [(&'static str, &Vec<f64>); 16] {
    [
        ("s", &p.s_m),
        ("x", &p.x_m),
        ("y", &p.y_m),
        ("psi", &p.psi_rad),
        ("e_y", &p.e_y_m),
        ("e_psi", &p.e_psi_rad),
        ("vx", &p.vx_m_s),
        ("vy", &p.vy_m_s),
        ("yaw_rate", &p.yaw_rate_rad_s),
        ("steer", &p.steer_rad),
        ("a_x", &p.a_x_m_s2),
        ("t", &p.t_s),
        ("kappa", &p.kappa_1_m),
        ("dt", &p.dt_s),
        ("mu_dvy", &p.mu_dvy_m_s2),
        ("mu_dyaw_rate", &p.mu_dyaw_rate_rad_s2),
    ]
}

fn format_err(path: &Path, message: impl std::fmt::Display) -> PlanError {
    PlanError::Artefact(ArtefactError::Format {
        path: path.to_path_buf(),
        message: message.to_string(),
    })
}

/// Writes `plan` to `path` atomically with `header` (its schema must be `pitwall.plan`).
pub fn write(path: &Path, plan: &Plan, header: &Header) -> Result<(), PlanError> {
    assert_eq!(
        header.schema, PLAN_SCHEMA,
        "plan files carry the plan schema"
    );
    let cols: Vec<Column> = columns(plan)
        .iter()
        .map(|(name, v)| Column::new((*name).into(), v.as_slice()))
        .collect();
    let mut df = DataFrame::new(plan.len(), cols).map_err(|e| format_err(path, e))?;
    let summary = serde_json::to_string(&plan.summary).map_err(|e| format_err(path, e))?;
    let log = serde_json::to_string(&plan.log).map_err(|e| format_err(path, e))?;
    let kv = KeyValueMetadata::from_static(vec![
        ("pitwall".to_string(), header.to_json()),
        (SUMMARY_KEY.to_string(), summary),
        (LOG_KEY.to_string(), log),
    ]);
    artefact::write_atomic(path, |f| {
        ParquetWriter::new(&mut *f)
            .with_key_value_metadata(Some(kv))
            .finish(&mut df)
            .map(|_| ())
            .map_err(|e| std::io::Error::other(e.to_string()))
    })?;
    Ok(())
}

/// Reads a plan file: its header and the plan. Refuses files of another schema or a newer
/// version, and files with missing columns or non-finite values.
pub fn read(path: &Path) -> Result<(Header, Plan), PlanError> {
    let file = std::fs::File::open(path).map_err(|source| ArtefactError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut reader = ParquetReader::new(file);
    let meta = reader
        .get_metadata()
        .map_err(|e| format_err(path, format!("not a Parquet file: {e}")))?
        .clone();
    let kv = |key: &str| -> Option<String> {
        meta.key_value_metadata()
            .as_ref()
            .and_then(|kv| kv.iter().find(|k| k.key == key))
            .and_then(|k| k.value.clone())
    };
    let header_text = kv("pitwall").ok_or_else(|| ArtefactError::NoHeader {
        path: path.to_path_buf(),
        what: "no `pitwall` key in the Parquet metadata".into(),
    })?;
    let header: Header = serde_json::from_str(&header_text)
        .map_err(|e| format_err(path, format!("bad pitwall header: {e}")))?;
    header.check(path, PLAN_SCHEMA, PLAN_VERSION)?;
    let summary: PlanSummary =
        serde_json::from_str(&kv(SUMMARY_KEY).ok_or_else(|| PlanError::BadPlanFile {
            path: path.to_path_buf(),
            message: format!("no `{SUMMARY_KEY}` metadata: re-create the plan with `pitwall plan`"),
        })?)
        .map_err(|e| format_err(path, format!("bad plan summary: {e}")))?;
    let log = kv(LOG_KEY)
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let df = reader.finish().map_err(|e| format_err(path, e))?;
    let col = |name: &str| -> Result<Vec<f64>, PlanError> {
        let c = df.column(name).map_err(|_| PlanError::BadPlanFile {
            path: path.to_path_buf(),
            message: format!(
                "missing column `{name}` (found: {}): pass a plan written by `pitwall plan`",
                df.get_column_names()
                    .iter()
                    .map(|s| s.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })?;
        let c = c
            .cast(&DataType::Float64)
            .map_err(|e| format_err(path, e))?;
        let v: Vec<f64> = c
            .f64()
            .map_err(|e| format_err(path, e))?
            .iter()
            .map(|v| v.unwrap_or(f64::NAN))
            .collect();
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(PlanError::BadPlanFile {
                path: path.to_path_buf(),
                message: format!("column `{name}` row {i} is not a finite number"),
            });
        }
        Ok(v)
    };
    let plan = Plan {
        s_m: col("s")?,
        x_m: col("x")?,
        y_m: col("y")?,
        psi_rad: col("psi")?,
        e_y_m: col("e_y")?,
        e_psi_rad: col("e_psi")?,
        vx_m_s: col("vx")?,
        vy_m_s: col("vy")?,
        yaw_rate_rad_s: col("yaw_rate")?,
        steer_rad: col("steer")?,
        a_x_m_s2: col("a_x")?,
        t_s: col("t")?,
        kappa_1_m: col("kappa")?,
        dt_s: col("dt")?,
        mu_dvy_m_s2: col("mu_dvy")?,
        mu_dyaw_rate_rad_s2: col("mu_dyaw_rate")?,
        summary,
        log,
    };
    let bad = |message: String| PlanError::BadPlanFile {
        path: path.to_path_buf(),
        message,
    };
    if plan.len() < 2 {
        return Err(bad(format!(
            "{} rows; a plan has at least 2 stages",
            plan.len()
        )));
    }
    if plan.s_m.windows(2).any(|w| w[1] <= w[0])
        || plan.s_m[plan.len() - 1] >= plan.summary.track_length_m
    {
        return Err(bad(
            "column `s` must increase strictly within [0, track_length_m)".into(),
        ));
    }
    if plan.t_s.windows(2).any(|w| w[1] <= w[0])
        || plan.summary.lap_time_s <= plan.t_s[plan.len() - 1]
    {
        return Err(bad(
            "column `t` must increase strictly and end before the lap time".into(),
        ));
    }
    Ok((header, plan))
}
