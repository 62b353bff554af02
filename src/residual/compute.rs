//! The residual computation: planning and MPC targets with the candidate features.

use serde::{Deserialize, Serialize};

use super::{LapData, ResidualError, SampledRoad};
use crate::vehicle::{Model, signals};

/// Residual names in state order (`plan_<name>`, `mpc_<name>` in the residual table).
pub const RESIDUAL_NAMES: [&str; 6] = ["dvx", "dvy", "dyaw_rate", "de_psi", "de_y", "ds"];

/// Where the MPC target linearises the Euler step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum LinearizationPoint {
    /// Around the measured state and input one MPC step earlier, `x_bar_k = x(t_k - dt)`,
    /// `u_bar_k = u(t_k - dt)`: the "measured state shifted one step" stand-in for the MPC's
    /// previous solution, so the target contains the linearisation error the MPC sees.
    #[default]
    Previous,
    /// Around the current sample, `x_bar_k = x_k`: the target is then the one-step error of
    /// the nonlinear Euler step alone (no linearisation error).
    Current,
}

/// Settings of the residual computation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResidualConfig {
    /// MPC step (s); default 0.05 (the paper's 20 Hz controller).
    pub dt_s: f64,
    /// Linearisation point of the MPC target; default [`LinearizationPoint::Previous`].
    pub linearize_at: LinearizationPoint,
    /// Rows slower than this are dropped (m/s); default 3: slip angles `atan(v / vx)` are
    /// dominated by noise near standstill.
    pub min_speed_m_s: f64,
}

impl Default for ResidualConfig {
    fn default() -> Self {
        Self {
            dt_s: 0.05,
            linearize_at: LinearizationPoint::Previous,
            min_speed_m_s: 3.0,
        }
    }
}

impl ResidualConfig {
    /// Checks every setting.
    pub fn validate(&self) -> Result<(), ResidualError> {
        let bad = |name: &str, value: f64, need: &str| {
            Err(ResidualError::InvalidConfig {
                name: name.into(),
                value: value.to_string(),
                need: need.into(),
            })
        };
        if !(self.dt_s.is_finite() && self.dt_s > 0.0 && self.dt_s <= 1.0) {
            return bad("dt", self.dt_s, "an MPC step in seconds, 0 < dt <= 1");
        }
        if !(self.min_speed_m_s.is_finite() && self.min_speed_m_s > 0.0) {
            return bad(
                "min-speed",
                self.min_speed_m_s,
                "a positive speed in m/s (the model divides by vx)",
            );
        }
        Ok(())
    }
}

/// What happened to the rows, and the sampling found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResidualDiagnostics {
    /// Rows read from the lap table.
    pub rows_in: usize,
    /// Rows dropped for null or non-finite values.
    pub rows_invalid: usize,
    /// Rows dropped below the minimum speed.
    pub rows_slow: usize,
    /// Rows dropped because `t - dt` or `t + dt` falls outside their contiguous segment.
    pub rows_edge: usize,
    /// Rows in the residual table.
    pub rows_out: usize,
    /// Median sample step of the lap table (s).
    pub sample_step_s: f64,
    /// MPC step (s).
    pub mpc_dt_s: f64,
    /// Whether `dt` is not a whole number of sample steps, so `x(t +- dt)` is interpolated.
    pub interpolated: bool,
    /// Whether unwrapped progress was reconstructed from `s` (no `s_total` column).
    pub s_total_reconstructed: bool,
    /// Contiguous segments in the table.
    pub segments: usize,
    /// Augmentations of the vehicle that acted on the targets.
    pub effects: Vec<String>,
}

/// The residual table in typed columns.
#[derive(Debug, Clone, Default)]
pub struct ResidualSet {
    /// Time (s).
    pub t_s: Vec<f64>,
    /// Lap number.
    pub lap: Vec<i32>,
    /// Whether the lap is complete.
    pub lap_complete: Vec<bool>,
    /// Arc length in `[0, L)` (m).
    pub s_m: Vec<f64>,
    /// Unwrapped progress (m).
    pub s_total_m: Vec<f64>,
    /// Source log.
    pub source_file: Vec<String>,
    /// Candidate features in order (`vx, vy, yaw_rate, steer, accel_cmd, [pedal], steer_rate,
    /// accel_cmd_rate, [pedal_rate]`) and context columns (`e_psi, e_y, kappa`).
    pub columns: Vec<(String, Vec<f64>)>,
    /// Planning residuals `xdot_measured - f(x, u)`, per state (units of the derivative).
    pub plan: [Vec<f64>; 6],
    /// MPC residuals `x_{k+1} - (A_k x_k + B_k u_k + D_k)`, per state (units of the state).
    pub mpc: [Vec<f64>; 6],
}

/// The residual table and what happened on the way.
#[derive(Debug, Clone)]
pub struct ResidualOutput {
    /// The table.
    pub set: ResidualSet,
    /// Row accounting and sampling.
    pub diagnostics: ResidualDiagnostics,
}

/// Central differences in time within a segment (one-sided at its ends).
pub fn time_derivative(t: &[f64], v: &[f64]) -> Vec<f64> {
    let n = t.len();
    (0..n)
        .map(|i| {
            if n < 2 {
                return 0.0;
            }
            let (a, b) = match i {
                0 => (0, 1),
                _ if i == n - 1 => (n - 2, n - 1),
                _ => (i - 1, i + 1),
            };
            (v[b] - v[a]) / (t[b] - t[a])
        })
        .collect()
}

/// Linear interpolation of rows `r` of a segment at time `tq` (None outside the segment;
/// `tol` absorbs round-off in `t +- dt`).
fn interp_at(t: &[f64], tq: f64, tol: f64) -> Option<(usize, f64)> {
    let n = t.len();
    if n == 0 || tq < t[0] - tol || tq > t[n - 1] + tol {
        return None;
    }
    let tq = tq.clamp(t[0], t[n - 1]);
    let j = t.partition_point(|&x| x <= tq);
    if j == 0 {
        return Some((0, 0.0));
    }
    if j >= n {
        return Some((n - 1, 0.0));
    }
    let i = j - 1;
    let w = (tq - t[i]) / (t[j] - t[i]);
    // Snap to a sample when within round-off so that whole-step lookups are exact.
    if w < 1e-9 {
        Some((i, 0.0))
    } else if w > 1.0 - 1e-9 {
        Some((j, 0.0))
    } else {
        Some((i, w))
    }
}

/// Computes the planning and MPC residuals of every usable row.
///
/// `f` is the vehicle's nominal model with its augmentations; `steering_lag`,
/// `tire_relaxation` and the suspension lag of the load transfer (which act on signals over
/// time) filter the recorded steer, the slip angles and the acceleration per segment before
/// `f` is evaluated. The MPC target uses the same lagged steer as input, and steady-state slip
/// and load transfer in its linearisation (the Euler step the MPC uses has no such state).
pub fn compute(
    data: &LapData,
    model: &Model,
    config: &ResidualConfig,
) -> Result<ResidualOutput, ResidualError> {
    config.validate()?;
    let step = data
        .sample_step_s()
        .ok_or_else(|| ResidualError::TooFewRows {
            path: data.path.clone(),
            have: data.len(),
            need: 3,
            why: "no two rows with increasing time".into(),
        })?;
    let dt = config.dt_s;
    let ratio = dt / step;
    let mut diag = ResidualDiagnostics {
        rows_in: data.len() + data.rows_dropped,
        rows_invalid: data.rows_dropped,
        rows_slow: 0,
        rows_edge: 0,
        rows_out: 0,
        sample_step_s: step,
        mpc_dt_s: dt,
        interpolated: (ratio - ratio.round()).abs() > 1e-6,
        s_total_reconstructed: data.s_total_reconstructed,
        segments: 0,
        effects: Vec::new(),
    };
    if model.steering_lag.is_some() {
        diag.effects.push("steering_lag".into());
    }
    if model.relaxation_length_m.is_some() {
        diag.effects.push("tire_relaxation".into());
    }
    if model.load_transfer_tau_s.is_some() {
        diag.effects
            .push("load_transfer_longitudinal.tau_susp".into());
    }

    let has_pedal = data.pedal.is_some();
    let mut feature_names: Vec<&str> = vec!["vx", "vy", "yaw_rate", "steer", "accel_cmd"];
    if has_pedal {
        feature_names.push("pedal");
    }
    feature_names.extend(["steer_rate", "accel_cmd_rate"]);
    if has_pedal {
        feature_names.push("pedal_rate");
    }
    feature_names.extend(["e_psi", "e_y", "kappa"]);
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); feature_names.len()];
    let mut set = ResidualSet::default();

    let ranges = data.segment_ranges();
    diag.segments = ranges.len();
    for r in ranges {
        let t = &data.t_s[r.clone()];
        let x = &data.x[r.clone()];
        let steer = &data.steer_rad[r.clone()];
        let ax = &data.accel_cmd_m_s2[r.clone()];
        let road = SampledRoad::new(
            &x.iter().map(|v| v[5]).collect::<Vec<_>>(),
            &data.kappa_1_m[r.clone()],
            &data.grade_rad[r.clone()],
        );
        let sig = signals::segment_signals(model, t, x, steer, ax);
        let u: Vec<[f64; 2]> = (0..t.len()).map(|k| sig.input(k, ax[k])).collect();
        let steer_rate = time_derivative(t, steer);
        let accel_rate = time_derivative(t, ax);
        let pedal = data.pedal.as_ref().map(|p| &p[r.clone()]);
        let pedal_rate = pedal.map(|p| time_derivative(t, p));
        let tol = 1e-6 * step;
        let lerp = |(i, w): (usize, f64)| -> ([f64; 6], [f64; 2]) {
            if w == 0.0 {
                return (x[i], u[i]);
            }
            (
                std::array::from_fn(|j| x[i][j] * (1.0 - w) + x[i + 1][j] * w),
                std::array::from_fn(|j| u[i][j] * (1.0 - w) + u[i + 1][j] * w),
            )
        };
        for k in 0..t.len() {
            if x[k][0] < config.min_speed_m_s {
                diag.rows_slow += 1;
                continue;
            }
            let next = interp_at(t, t[k] + dt, tol);
            let bar = match config.linearize_at {
                LinearizationPoint::Previous => interp_at(t, t[k] - dt, tol),
                LinearizationPoint::Current => Some((k, 0.0)),
            };
            let (Some(next), Some(bar)) = (next, bar) else {
                diag.rows_edge += 1;
                continue;
            };
            let (x_next, _) = lerp(next);
            let (x_bar, u_bar) = lerp(bar);
            if x_bar[0] < config.min_speed_m_s {
                diag.rows_slow += 1;
                continue;
            }
            let f = model.derivatives_with(&model.params, &road, &x[k], &u[k], sig.row(k));
            let lin = model.linearize_euler(&road, &x_bar, &u_bar, dt);
            let xk = nalgebra::SVector::<f64, 6>::from_column_slice(&x[k]);
            let uk = nalgebra::SVector::<f64, 2>::from_column_slice(&u[k]);
            let pred = lin.a * xk + lin.b * uk + lin.d;
            let i = r.start + k;
            for j in 0..6 {
                set.plan[j].push(data.xdot[i][j] - f[j]);
                set.mpc[j].push(x_next[j] - pred[j]);
            }
            set.t_s.push(t[k]);
            set.lap.push(data.lap[i]);
            set.lap_complete.push(data.lap_complete[i]);
            set.s_m.push(data.s_m[i]);
            set.s_total_m.push(x[k][5]);
            set.source_file.push(data.source_file[i].clone());
            let mut c = 0;
            let mut push = |v: f64| {
                cols[c].push(v);
                c += 1;
            };
            push(x[k][0]);
            push(x[k][1]);
            push(x[k][2]);
            push(steer[k]);
            push(ax[k]);
            if let Some(p) = pedal {
                push(p[k]);
            }
            push(steer_rate[k]);
            push(accel_rate[k]);
            if let Some(p) = &pedal_rate {
                push(p[k]);
            }
            push(x[k][3]);
            push(x[k][4]);
            push(data.kappa_1_m[i]);
        }
    }
    diag.rows_out = set.t_s.len();
    set.columns = feature_names
        .iter()
        .map(|s| s.to_string())
        .zip(cols)
        .collect();
    if set.t_s.is_empty() {
        return Err(ResidualError::TooFewRows {
            path: data.path.clone(),
            have: 0,
            need: 1,
            why: format!(
                "{} slower than {} m/s, {} without a sample {} s before and after",
                diag.rows_slow, config.min_speed_m_s, diag.rows_edge, dt
            ),
        });
    }
    Ok(ResidualOutput {
        set,
        diagnostics: diag,
    })
}

impl ResidualSet {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// A named column (`vx`, `steer_rate`, ...).
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.columns
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_slice())
    }

    /// The table as a polars `DataFrame` with the column names of `DESIGN.md`.
    pub fn to_dataframe(&self) -> Result<polars::prelude::DataFrame, ResidualError> {
        use polars::prelude::*;
        let mut cols = vec![
            Column::new("t".into(), self.t_s.clone()),
            Column::new("lap".into(), self.lap.clone()),
            Column::new("lap_complete".into(), self.lap_complete.clone()),
            Column::new("s".into(), self.s_m.clone()),
            Column::new("s_total".into(), self.s_total_m.clone()),
            Column::new("source_file".into(), self.source_file.clone()),
        ];
        for (n, v) in &self.columns {
            cols.push(Column::new(n.as_str().into(), v.clone()));
        }
        for (prefix, vals) in [("plan", &self.plan), ("mpc", &self.mpc)] {
            for (j, name) in RESIDUAL_NAMES.iter().enumerate() {
                cols.push(Column::new(
                    format!("{prefix}_{name}").into(),
                    vals[j].clone(),
                ));
            }
        }
        DataFrame::new(self.len(), cols).map_err(|e| ResidualError::table("<memory>", e))
    }
}
