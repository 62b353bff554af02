//! Per-state, per-lap summary of a residual table (mean, RMS, 95th percentile of |residual|),
//! computed by the SQL in `queries/residuals_summary_*.sql` through polars SQL.

use polars::prelude::*;
use polars::sql::SQLContext;
use serde::{Deserialize, Serialize};

use super::{RESIDUAL_NAMES, ResidualError};

/// Summary of one residual column over all rows (`{col}` is the column).
pub const SQL_SUMMARY_ALL: &str = include_str!("../../queries/residuals_summary_all.sql");
/// Summary of one residual column per lap.
pub const SQL_SUMMARY_BY_LAP: &str = include_str!("../../queries/residuals_summary_by_lap.sql");

/// One line of the summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryRow {
    /// `plan` or `mpc`.
    pub target: String,
    /// Residual name (`dvx`, ..., `ds`).
    pub state: String,
    /// Lap, or `None` for all rows.
    pub lap: Option<i32>,
    /// Rows.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Root mean square.
    pub rms: f64,
    /// 95th percentile of the absolute value.
    pub p95_abs: f64,
}

/// Runs one query template on `df` (registered as `residuals`) with `{col}` replaced.
pub fn run_template(df: &DataFrame, template: &str, col: &str) -> Result<DataFrame, ResidualError> {
    let ctx = SQLContext::new();
    ctx.register("residuals", df.clone().lazy());
    let mut ctx = ctx;
    let sql = template.replace("{col}", &format!("\"{col}\""));
    ctx.execute(&sql)
        .and_then(|lf| lf.collect())
        .map_err(|e| ResidualError::table("<residual table>", format!("query on `{col}`: {e}")))
}

fn get_f64(df: &DataFrame, name: &str, i: usize) -> f64 {
    df.column(name)
        .ok()
        .and_then(|c| c.cast(&DataType::Float64).ok())
        .and_then(|c| c.f64().ok().and_then(|ca| ca.get(i)))
        .unwrap_or(f64::NAN)
}

/// The summary of every residual column of `df` (both targets, six states), all rows first,
/// then per lap.
pub fn summarize(df: &DataFrame) -> Result<Vec<SummaryRow>, ResidualError> {
    let mut out = Vec::new();
    for target in ["plan", "mpc"] {
        for state in RESIDUAL_NAMES {
            let col = format!("{target}_{state}");
            if df.column(&col).is_err() {
                continue;
            }
            let all = run_template(df, SQL_SUMMARY_ALL, &col)?;
            out.push(SummaryRow {
                target: target.into(),
                state: state.into(),
                lap: None,
                n: get_f64(&all, "n", 0) as usize,
                mean: get_f64(&all, "mean", 0),
                rms: get_f64(&all, "rms", 0),
                p95_abs: get_f64(&all, "p95_abs", 0),
            });
            let by = run_template(df, SQL_SUMMARY_BY_LAP, &col)?;
            for i in 0..by.height() {
                out.push(SummaryRow {
                    target: target.into(),
                    state: state.into(),
                    lap: Some(get_f64(&by, "lap", i) as i32),
                    n: get_f64(&by, "n", i) as usize,
                    mean: get_f64(&by, "mean", i),
                    rms: get_f64(&by, "rms", i),
                    p95_abs: get_f64(&by, "p95_abs", i),
                });
            }
        }
    }
    Ok(out)
}

/// RMS over all rows of one target, keyed by residual name (the `--json` `rms_plan` object).
pub fn rms_object(rows: &[SummaryRow], target: &str) -> serde_json::Map<String, serde_json::Value> {
    rows.iter()
        .filter(|r| r.target == target && r.lap.is_none())
        .map(|r| (r.state.clone(), serde_json::json!(r.rms)))
        .collect()
}

/// The summary as a CSV body (no header block).
pub fn to_csv(rows: &[SummaryRow]) -> String {
    let mut s = String::from("target,state,lap,n,mean,rms,p95_abs\n");
    for r in rows {
        let lap = r.lap.map_or("all".to_string(), |l| l.to_string());
        s.push_str(&format!(
            "{},{},{},{},{:.6e},{:.6e},{:.6e}\n",
            r.target, r.state, lap, r.n, r.mean, r.rms, r.p95_abs
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sql_summary_matches_direct_computation() {
        let lap: Vec<i32> = (0..200).map(|i| i / 100 + 1).collect();
        let v: Vec<f64> = (0..200)
            .map(|i| ((i * 37) % 101) as f64 / 10.0 - 5.0)
            .collect();
        let df = DataFrame::new(
            200,
            vec![
                Column::new("lap".into(), lap.clone()),
                Column::new("plan_dvy".into(), v.clone()),
            ],
        )
        .unwrap();
        let rows = summarize(&df).unwrap();
        assert_eq!(rows.len(), 3);
        let direct = |vals: &[f64]| {
            let n = vals.len() as f64;
            let mean = vals.iter().sum::<f64>() / n;
            let rms = (vals.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
            let mut a: Vec<f64> = vals.iter().map(|x| x.abs()).collect();
            a.sort_by(f64::total_cmp);
            // Linear interpolation between order statistics at rank q (n - 1).
            let h = 0.95 * (n - 1.0);
            let lo = h.floor() as usize;
            let p95 = a[lo] + (h - lo as f64) * (a[(lo + 1).min(a.len() - 1)] - a[lo]);
            (mean, rms, p95)
        };
        for (row, vals) in rows.iter().zip([&v[..], &v[..100], &v[100..]]) {
            let (mean, rms, p95) = direct(vals);
            // 1e-12: sums of 100-200 values of size 5 in f64.
            assert!((row.mean - mean).abs() < 1e-12, "{row:?} vs {mean}");
            assert!((row.rms - rms).abs() < 1e-12, "{row:?} vs {rms}");
            assert!((row.p95_abs - p95).abs() < 1e-12, "{row:?} vs {p95}");
            assert_eq!(row.n, vals.len());
        }
        assert_eq!(rows[1].lap, Some(1));
        assert_eq!(rows[2].lap, Some(2));
    }
}
