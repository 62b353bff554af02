//! Tables that are queries over the residual table, run through polars SQL
//! (`queries/features_*.sql`): per-lap correlations and binned residual profiles.

use polars::prelude::*;
use serde::{Deserialize, Serialize};

use super::FeatureError;
use crate::residual::summary::run_template;

/// Per-lap correlation of a residual with a feature.
pub const SQL_PER_LAP: &str = include_str!("../../queries/features_per_lap.sql");
/// Binned profile of a residual against a feature.
pub const SQL_BINNED: &str = include_str!("../../queries/features_binned.sql");

/// One lap's correlation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LapCorrelation {
    /// Lap.
    pub lap: i32,
    /// Rows.
    pub n: usize,
    /// Pearson correlation in that lap.
    pub pearson: f64,
}

/// One bin of a profile.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bin {
    /// Bin index from the lowest value.
    pub bin: i64,
    /// Rows.
    pub n: usize,
    /// Mean feature value in the bin.
    pub feature_mean: f64,
    /// Mean residual.
    pub residual_mean: f64,
    /// Standard deviation of the residual.
    pub residual_std: f64,
}

fn num(df: &DataFrame, name: &str, i: usize) -> f64 {
    df.column(name)
        .ok()
        .and_then(|c| c.cast(&DataType::Float64).ok())
        .and_then(|c| c.f64().ok().and_then(|ca| ca.get(i)))
        .unwrap_or(f64::NAN)
}

fn fill(template: &str, target: &str, feature: &str) -> String {
    template
        .replace("{target}", &format!("\"{target}\""))
        .replace("{feature}", &format!("\"{feature}\""))
}

/// Per-lap Pearson correlation of column `target` with column `feature` of `df`.
pub fn per_lap_correlation(
    df: &DataFrame,
    target: &str,
    feature: &str,
) -> Result<Vec<LapCorrelation>, FeatureError> {
    let out = run_template(df, &fill(SQL_PER_LAP, target, feature), "")?;
    Ok((0..out.height())
        .map(|i| LapCorrelation {
            lap: num(&out, "lap", i) as i32,
            n: num(&out, "n", i) as usize,
            pearson: num(&out, "pearson", i),
        })
        .collect())
}

/// Profile of `target` in `bins` equal-width bins of `feature` over its range in `df`.
pub fn binned_profile(
    df: &DataFrame,
    target: &str,
    feature: &str,
    bins: usize,
) -> Result<Vec<Bin>, FeatureError> {
    let col = df
        .column(feature)
        .ok()
        .and_then(|c| c.cast(&DataType::Float64).ok());
    let (lo, hi) = match col.as_ref().and_then(|c| c.f64().ok()) {
        Some(ca) => (ca.min().unwrap_or(0.0), ca.max().unwrap_or(0.0)),
        None => (0.0, 0.0),
    };
    let width = ((hi - lo) / bins as f64).max(1e-12);
    let sql = fill(SQL_BINNED, target, feature)
        .replace("{lo}", &format!("{lo:.15}"))
        .replace("{width}", &format!("{width:.15}"))
        .replace("{bins}", &bins.to_string());
    let out = run_template(df, &sql, "")?;
    Ok((0..out.height())
        .map(|i| Bin {
            bin: num(&out, "bin", i) as i64,
            n: num(&out, "n", i) as usize,
            feature_mean: num(&out, "feature_mean", i),
            residual_mean: num(&out, "residual_mean", i),
            residual_std: num(&out, "residual_std", i),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sql_tables_match_direct_computation() {
        let n = 300;
        let lap: Vec<i32> = (0..n).map(|i| (i / 100) as i32 + 1).collect();
        let x: Vec<f64> = (0..n).map(|i| ((i * 7919) % 1000) as f64 / 100.0).collect();
        let y: Vec<f64> = x
            .iter()
            .enumerate()
            .map(|(i, v)| v * v + (i % 3) as f64)
            .collect();
        let df = DataFrame::new(
            n,
            vec![
                Column::new("lap".into(), lap),
                Column::new("vy".into(), x.clone()),
                Column::new("plan_dvy".into(), y.clone()),
            ],
        )
        .unwrap();
        let pl = per_lap_correlation(&df, "plan_dvy", "vy").unwrap();
        assert_eq!(pl.len(), 3);
        for (k, row) in pl.iter().enumerate() {
            let r = super::super::stats::pearson(
                &x[k * 100..(k + 1) * 100],
                &y[k * 100..(k + 1) * 100],
            );
            // Two summation orders of 100 terms.
            assert!((row.pearson - r).abs() < 1e-12, "{row:?} vs {r}");
            assert_eq!(row.n, 100);
        }
        let bins = binned_profile(&df, "plan_dvy", "vy", 5).unwrap();
        assert_eq!(bins.iter().map(|b| b.n).sum::<usize>(), n);
        assert_eq!(bins.len(), 5);
        // Bin 0 holds x in [0, 1.998): its mean residual is the direct one.
        let (lo, hi) = (0.0, 9.99);
        let w = (hi - lo) / 5.0;
        let in0: Vec<usize> = (0..n).filter(|&i| x[i] < lo + w).collect();
        let m0 = in0.iter().map(|&i| y[i]).sum::<f64>() / in0.len() as f64;
        assert_eq!(bins[0].n, in0.len());
        assert!((bins[0].residual_mean - m0).abs() < 1e-12);
    }
}
