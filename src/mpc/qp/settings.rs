//! Settings of the interior-point QP solver: iteration and time limits, tolerances, polish.

use super::QpError;

/// Solver settings. The defaults meet the benchmark's accuracy target (first steer within
/// 1e-6 rad of the exact optimum) with margin.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSettings {
    /// Maximum interior-point iterations (each one Riccati factorisation, two solves).
    pub max_iter: u32,
    /// Wall-clock budget of one solve, seconds (checked once per iteration); infinite: none.
    pub time_limit_s: f64,
    /// Stationarity tolerance, relative to `1 + ` the largest gradient datum.
    pub tol_stat_rel: f64,
    /// Primal feasibility tolerance (dynamics and bounds), in the units of the state / input.
    pub tol_feas_abs: f64,
    /// Average complementarity `t'lambda / m` at which the solve stops, in cost units.
    pub tol_gap_abs: f64,
    /// Fraction of the step to the boundary of the positive orthant (the `0.995` of Mehrotra).
    pub step_fraction: f64,
    /// After convergence, fix the identified active set and solve the equality-constrained
    /// KKT system exactly (penalty + iterative refinement), keeping the result only if it is
    /// primal and dual feasible. Removes the interior point's bias on weakly curved inputs.
    pub polish: bool,
    /// On failure with hard state bounds, solve a phase-I problem to tell an infeasible QP
    /// (status `Infeasible`) from a numerical failure.
    pub detect_infeasibility: bool,
    /// A track slack above this counts as active (metres).
    pub slack_active_tol_m: f64,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iter: 50,
            time_limit_s: f64::INFINITY,
            tol_stat_rel: 1e-9,
            tol_feas_abs: 1e-9,
            tol_gap_abs: 1e-10,
            step_fraction: 0.995,
            polish: true,
            detect_infeasibility: true,
            slack_active_tol_m: 1e-6,
        }
    }
}

impl QpSettings {
    /// Checks every setting's range.
    pub fn validate(&self) -> Result<(), QpError> {
        let positive = |field: &'static str, v: f64| {
            if v > 0.0 && !v.is_nan() {
                Ok(())
            } else {
                Err(QpError::InvalidSetting {
                    field,
                    value: v,
                    fix: "pass a positive number",
                })
            }
        };
        if self.max_iter == 0 {
            return Err(QpError::InvalidSetting {
                field: "max_iter",
                value: 0.0,
                fix: "pass at least 1 iteration",
            });
        }
        if self.time_limit_s.is_nan() || self.time_limit_s < 0.0 {
            return Err(QpError::InvalidSetting {
                field: "time_limit_s",
                value: self.time_limit_s,
                fix: "pass a non-negative number of seconds (f64::INFINITY: no limit)",
            });
        }
        positive("tol_stat_rel", self.tol_stat_rel)?;
        positive("tol_feas_abs", self.tol_feas_abs)?;
        positive("tol_gap_abs", self.tol_gap_abs)?;
        positive("slack_active_tol_m", self.slack_active_tol_m)?;
        if !(self.step_fraction > 0.0 && self.step_fraction < 1.0) {
            return Err(QpError::InvalidSetting {
                field: "step_fraction",
                value: self.step_fraction,
                fix: "pass a number in (0, 1), e.g. 0.995",
            });
        }
        Ok(())
    }
}
