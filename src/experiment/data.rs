//! The GP data of one lap and the union of laps (the paper's eq. 16).
//!
//! A lap's rows come from its lap table (what `pitwall ingest` makes of the recording)
//! through [`crate::residual::compute`]: features `z` (by residual-table name) and the four
//! targets `plan_dvy, plan_dyaw_rate` (continuous time) and `mpc_dvy, mpc_dyaw_rate`
//! (per MPC step). The union keeps the laps in iteration order, so the first rows of the data
//! of iteration `i` are the data of iteration `i - 1`.

use std::path::Path;

use super::{ExperimentError, GpKind};
use crate::residual::{self, LapData, ResidualConfig};
use crate::vehicle::{Model, VehicleParams};

/// GP rows of one or more laps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LapRows {
    /// Feature columns, in the experiment's feature order.
    pub features: Vec<Vec<f64>>,
    /// `plan_dvy`, `plan_dyaw_rate` (m/s^2, rad/s^2).
    pub plan: [Vec<f64>; 2],
    /// `mpc_dvy`, `mpc_dyaw_rate` (m/s, rad/s per MPC step).
    pub mpc: [Vec<f64>; 2],
}

impl LapRows {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.plan[0].len()
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Targets of one GP.
    pub fn targets(&self, kind: GpKind) -> &[Vec<f64>; 2] {
        match kind {
            GpKind::Plan => &self.plan,
            GpKind::Mpc => &self.mpc,
        }
    }

    /// Appends `other`'s rows after this one's.
    pub fn append(&mut self, other: &LapRows) {
        if self.features.is_empty() {
            self.features = vec![Vec::new(); other.features.len()];
        }
        assert_eq!(self.features.len(), other.features.len(), "same features");
        for (a, b) in self.features.iter_mut().zip(&other.features) {
            a.extend_from_slice(b);
        }
        for k in 0..2 {
            self.plan[k].extend_from_slice(&other.plan[k]);
            self.mpc[k].extend_from_slice(&other.mpc[k]);
        }
    }

    /// Rows `z` row-major (`len * n_features`), for batched prediction.
    pub fn feature_rows(&self) -> Vec<f64> {
        let d = self.features.len();
        let mut z = Vec::with_capacity(self.len() * d);
        for i in 0..self.len() {
            z.extend(self.features.iter().map(|c| c[i]));
        }
        z
    }
}

/// The residual rows of a lap table.
pub fn lap_rows(
    laps: &LapData,
    vehicle: &VehicleParams,
    features: &[String],
    config: &ResidualConfig,
) -> Result<LapRows, ExperimentError> {
    let out = residual::compute(laps, &Model::new(vehicle), config)?;
    let set = out.set;
    let mut cols = Vec::with_capacity(features.len());
    for f in features {
        let c = set
            .columns
            .iter()
            .find(|(n, _)| n == f)
            .map(|(_, v)| v.clone())
            .ok_or_else(|| ExperimentError::BadConfig {
                field: "features",
                value: f.clone(),
                need: format!(
                    "a residual-table feature column ({})",
                    set.columns
                        .iter()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?;
        cols.push(c);
    }
    Ok(LapRows {
        features: cols,
        plan: [set.plan[1].clone(), set.plan[2].clone()],
        mpc: [set.mpc[1].clone(), set.mpc[2].clone()],
    })
}

/// The rows of a lap-table file.
pub fn read_lap_rows(
    path: &Path,
    vehicle: &VehicleParams,
    features: &[String],
    config: &ResidualConfig,
) -> Result<LapRows, ExperimentError> {
    let laps = residual::io::read_lap_table(path)?;
    lap_rows(&laps, vehicle, features, config)
}

/// A method's data set: the union of its laps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    /// Iterations whose laps are in the set, in order.
    pub iterations: Vec<usize>,
    /// Lap-table files, one per iteration in `iterations`.
    pub sources: Vec<String>,
    /// Rows per lap.
    pub rows_per_lap: Vec<usize>,
    /// All rows.
    pub rows: LapRows,
}

impl Dataset {
    /// Adds the lap of `iteration` read from `source`.
    pub fn push(&mut self, iteration: usize, source: &str, lap: &LapRows) {
        self.iterations.push(iteration);
        self.sources.push(source.to_string());
        self.rows_per_lap.push(lap.len());
        self.rows.append(lap);
    }
}

/// Mean absolute value of a column; NaN when empty.
pub fn mean_abs(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().map(|x| x.abs()).sum::<f64>() / v.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(a: f64, n: usize) -> LapRows {
        LapRows {
            features: vec![vec![a; n], vec![a + 1.0; n]],
            plan: [vec![a; n], vec![-a; n]],
            mpc: [vec![2.0 * a; n], vec![-2.0 * a; n]],
        }
    }

    #[test]
    fn the_union_keeps_laps_in_order_and_extends_the_previous_set() {
        let mut d = Dataset::default();
        d.push(0, "it00", &rows(1.0, 3));
        let before = d.rows.clone();
        d.push(2, "it02", &rows(5.0, 2));
        assert_eq!(d.iterations, vec![0, 2]);
        assert_eq!(d.rows_per_lap, vec![3, 2]);
        assert_eq!(d.rows.len(), 5);
        // The first rows are the previous set (the GP's CG warm start relies on it).
        for (c, b) in d.rows.features.iter().zip(&before.features) {
            assert_eq!(&c[..3], &b[..]);
        }
        assert_eq!(d.rows.mpc[1], vec![-2.0, -2.0, -2.0, -10.0, -10.0]);
        assert_eq!(d.rows.feature_rows()[..4], [1.0, 2.0, 1.0, 2.0]);
        assert_eq!(mean_abs(&[-1.0, 3.0]), 2.0);
        assert!(mean_abs(&[]).is_nan());
    }
}
