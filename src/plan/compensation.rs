//! Modelling-error compensation of the planning model (the paper's eq. 10):
//! `f_plan(x_k, u_k) = f(x_k, u_k) + mu_plan(z(x_hat_k, u_hat_k))`.
//!
//! The compensation is evaluated once per solve at the previous solution `(x_hat, u_hat)` and
//! held constant inside the NLP (the paper's trick: the GP is not differentiated, so the NLP
//! stays as smooth and cheap as the nominal one). It acts on `vy'` and `yaw_rate'` only,
//! in continuous-time units of the state derivative (m/s^2, rad/s^2), like the residual
//! table's `plan_dvy`, `plan_dyaw_rate`.

use super::PlanError;

/// One stage of a trajectory as the compensation sees it (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StagePoint {
    /// Arc length (m).
    pub s_m: f64,
    /// States `[vx, vy, yaw_rate, e_psi, e_y]`.
    pub x: [f64; 5],
    /// Inputs `[steer, a_x]`.
    pub u: [f64; 2],
}

/// A constant-per-stage correction of the planning model.
pub trait PlanCompensation {
    /// Offsets `[d vy', d yaw_rate']` at each stage (m/s^2, rad/s^2).
    fn offsets(&self, stages: &[StagePoint]) -> Result<Vec<[f64; 2]>, PlanError>;

    /// A short name for the plan's metadata.
    fn name(&self) -> String;
}

/// No compensation: the nominal model.
#[derive(Debug, Clone, Copy, Default)]
pub struct ZeroCompensation;

impl PlanCompensation for ZeroCompensation {
    fn offsets(&self, stages: &[StagePoint]) -> Result<Vec<[f64; 2]>, PlanError> {
        Ok(vec![[0.0; 2]; stages.len()])
    }

    fn name(&self) -> String {
        "none".into()
    }
}

/// A compensation given by a closure of one stage (tests, synthetic effects).
pub struct FnCompensation<F: Fn(&StagePoint) -> [f64; 2]> {
    /// The function.
    pub f: F,
    /// Its name.
    pub label: String,
}

impl<F: Fn(&StagePoint) -> [f64; 2]> PlanCompensation for FnCompensation<F> {
    fn offsets(&self, stages: &[StagePoint]) -> Result<Vec<[f64; 2]>, PlanError> {
        Ok(stages.iter().map(&self.f).collect())
    }

    fn name(&self) -> String {
        self.label.clone()
    }
}

/// A plan quantity a compensation model may use as a feature, by its column name.
///
/// Names follow the residual table (`../shared/spec/LOG_FORMAT.md`, DESIGN.md): states by
/// their log names, `steer`, and `accel_cmd` for the longitudinal input `a_x`.
pub fn feature_value(name: &str, p: &StagePoint) -> Option<f64> {
    Some(match name {
        "vx" => p.x[0],
        "vy" => p.x[1],
        "yaw_rate" => p.x[2],
        "e_psi" => p.x[3],
        "e_y" => p.x[4],
        "steer" => p.u[0],
        "accel_cmd" | "a_x" => p.u[1],
        "s" => p.s_m,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_gives_zeros_and_features_resolve() {
        let p = StagePoint {
            s_m: 3.0,
            x: [30.0, 0.5, 0.2, 0.01, -1.0],
            u: [0.05, 2.0],
        };
        assert_eq!(
            ZeroCompensation.offsets(&[p, p]).unwrap(),
            vec![[0.0; 2]; 2]
        );
        assert_eq!(feature_value("vy", &p), Some(0.5));
        assert_eq!(feature_value("yaw_rate", &p), Some(0.2));
        assert_eq!(feature_value("steer", &p), Some(0.05));
        assert_eq!(feature_value("accel_cmd", &p), Some(2.0));
        assert_eq!(feature_value("pedal", &p), None);
    }
}
