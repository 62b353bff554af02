//! Modelling-error compensation of the planning model (the paper's eq. 10):
//! `f_plan(x_k, u_k) = f(x_k, u_k) + mu_plan(z(x_hat_k, u_hat_k))`.
//!
//! The compensation is evaluated once per solve at the previous solution `(x_hat, u_hat)` and
//! held constant inside the NLP (the paper's trick: the GP is not differentiated, so the NLP
//! stays as smooth and cheap as the nominal one). It acts on `vy'` and `yaw_rate'` only,
//! in continuous-time units of the state derivative (m/s^2, rad/s^2), like the residual
//! table's `plan_dvy`, `plan_dyaw_rate`.

use super::PlanError;
use crate::gp::GpModel;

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

/// Output names a planning GP may carry, with the offset slot they fill: as written by
/// `pitwall gp fit --target plan --outputs dvy,dyaw_rate` (`plan_dvy`, `plan_dyaw_rate`), or
/// unprefixed when fitted without `--target`.
const OUTPUTS: [(&str, &str, usize); 2] =
    [("plan_dvy", "dvy", 0), ("plan_dyaw_rate", "dyaw_rate", 1)];

/// The GP compensation of the planning model (the paper's `mu_plan`): a [`GpModel`] whose
/// features are plan quantities ([`feature_value`] names, plus `steer_rate` and
/// `accel_cmd_rate`) and whose outputs include `plan_dvy` and/or `plan_dyaw_rate`. A missing
/// output compensates nothing (offset 0); other outputs (e.g. `plan_dvx`) are ignored, since
/// the paper compensates `vy'` and `yaw_rate'` only.
pub struct GpCompensation {
    model: GpModel,
    label: String,
    /// Model output index feeding each offset slot.
    slots: [Option<usize>; 2],
}

impl GpCompensation {
    /// Wraps a model; `label` names it in errors and in the plan's metadata (the file name).
    /// Fails when a feature is not a plan quantity or no output is a planning residual.
    pub fn new(model: GpModel, label: impl Into<String>) -> Result<Self, PlanError> {
        let label = label.into();
        let probe = StagePoint::default();
        for f in model.feature_names() {
            if feature_value(f, &probe).is_none() && !is_rate(f) {
                return Err(PlanError::Compensation {
                    source_name: label,
                    feature: f.clone(),
                    fix: "fit the planning GP on features among vx, vy, yaw_rate, e_psi, e_y, \
                          steer, accel_cmd, steer_rate, accel_cmd_rate"
                        .into(),
                });
            }
        }
        let names = model.output_names();
        let mut slots = [None; 2];
        for (prefixed, bare, slot) in OUTPUTS {
            slots[slot] = names.iter().position(|n| n == prefixed || n == bare);
        }
        if slots.iter().all(Option::is_none) {
            return Err(PlanError::CompensationModel {
                path: label.into(),
                message: format!(
                    "outputs `{}` include neither plan_dvy nor plan_dyaw_rate: fit the planning \
                     GP with `pitwall gp fit --target plan --outputs dvy,dyaw_rate`",
                    names.join(",")
                ),
            });
        }
        Ok(Self {
            model,
            label,
            slots,
        })
    }

    /// Reads a model file (`pitwall.gp.model`) and wraps it.
    pub fn load(path: &std::path::Path) -> Result<Self, PlanError> {
        let (model, _) =
            GpModel::load_with_header(path).map_err(|e| PlanError::CompensationModel {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        Self::new(model, path.display().to_string())
    }

    /// The wrapped model.
    pub fn model(&self) -> &GpModel {
        &self.model
    }
}

fn is_rate(name: &str) -> bool {
    matches!(name, "steer_rate" | "accel_cmd_rate")
}

/// Periodic central-difference time rate of input `i` at each stage. The stage time step is
/// approximated by `ds / vx` (the curvature and heading terms of `s'` change it by a few per
/// cent at most, well inside the GP's own error on a rate feature).
fn input_rates(stages: &[StagePoint], i: usize) -> Vec<f64> {
    let n = stages.len();
    if n < 3 {
        return vec![0.0; n];
    }
    let lap_m = stages[n - 1].s_m + (stages[n - 1].s_m - stages[n - 2].s_m);
    (0..n)
        .map(|k| {
            let (a, b) = (&stages[(k + n - 1) % n], &stages[(k + 1) % n]);
            let ds = (b.s_m - a.s_m).rem_euclid(lap_m);
            let vx = stages[k].x[0].max(1.0);
            if ds > 0.0 {
                (b.u[i] - a.u[i]) * vx / ds
            } else {
                0.0
            }
        })
        .collect()
}

impl PlanCompensation for GpCompensation {
    fn offsets(&self, stages: &[StagePoint]) -> Result<Vec<[f64; 2]>, PlanError> {
        let features: Vec<Vec<f64>> = self
            .model
            .feature_names()
            .iter()
            .map(|f| match f.as_str() {
                "steer_rate" => input_rates(stages, 0),
                "accel_cmd_rate" => input_rates(stages, 1),
                // Checked in `new`.
                _ => stages
                    .iter()
                    .map(|p| feature_value(f, p).unwrap_or(0.0))
                    .collect(),
            })
            .collect();
        let pred = self.model.predict_table(&features);
        let mut out = vec![[0.0; 2]; stages.len()];
        for (slot, o) in self.slots.iter().enumerate() {
            if let Some(o) = *o {
                for (k, v) in pred.mean[o].iter().enumerate() {
                    if !v.is_finite() {
                        return Err(PlanError::CompensationModel {
                            path: self.label.clone().into(),
                            message: format!(
                                "output `{}` predicted {v} at stage {k}: refit the model",
                                self.model.output_names()[o]
                            ),
                        });
                    }
                    out[k][slot] = *v;
                }
            }
        }
        Ok(out)
    }

    fn name(&self) -> String {
        format!("gp:{}", self.label)
    }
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

    fn stages(n: usize) -> Vec<StagePoint> {
        (0..n)
            .map(|k| {
                let a = k as f64 / n as f64 * std::f64::consts::TAU;
                StagePoint {
                    s_m: 5.0 * k as f64,
                    x: [30.0 + a.sin(), 0.3 * a.cos(), 0.2 * a.sin(), 0.0, 0.0],
                    u: [0.05 * a.cos(), 1.0],
                }
            })
            .collect()
    }

    /// A GP conditioned on given targets at the stage points, fixed hyperparameters, no
    /// standardisation (zero targets would have no spread to standardise by).
    fn gp_on(pts: &[StagePoint], outputs: &[&str], targets: &[Vec<f64>]) -> GpModel {
        use crate::gp::{GpConfig, GpNames, Hyperparameters};
        let feats = ["vy", "yaw_rate", "steer"];
        let cols: Vec<Vec<f64>> = feats
            .iter()
            .map(|f| pts.iter().map(|p| feature_value(f, p).unwrap()).collect())
            .collect();
        let hyper = Hyperparameters {
            length_scales: vec![0.2, 0.1, 0.03],
            signal_std: 1.0,
            noise_std: 0.05,
        };
        let cfg = GpConfig {
            standardise: false,
            ..GpConfig::default()
        };
        GpModel::condition(
            &cols,
            targets,
            &GpNames::new(&feats, outputs),
            &vec![hyper; outputs.len()],
            &cfg,
        )
        .unwrap()
        .0
    }

    #[test]
    fn gp_compensation_maps_outputs_by_name() {
        let pts = stages(40);
        // Zero targets: the posterior mean is exactly zero (alpha = K^-1 0).
        let zero = gp_on(
            &pts,
            &["plan_dvy", "plan_dyaw_rate"],
            &[vec![0.0; 40], vec![0.0; 40]],
        );
        let c = GpCompensation::new(zero, "zero.gp").unwrap();
        assert_eq!(c.offsets(&pts).unwrap(), vec![[0.0; 2]; 40]);
        assert_eq!(c.name(), "gp:zero.gp");

        // Only a yaw output: it fills slot 1; an unrelated output is ignored. With noise std
        // 0.05 and 40 points the posterior mean at the training points reproduces a constant
        // target of 2 to within a few per cent of it (shrinkage sigma_n^2 / (sigma_f^2 + ...)).
        let m = gp_on(
            &pts,
            &["plan_dvx", "plan_dyaw_rate"],
            &[vec![5.0; 40], vec![2.0; 40]],
        );
        let c = GpCompensation::new(m, "yaw.gp").unwrap();
        let off = c.offsets(&pts).unwrap();
        for o in &off {
            assert_eq!(o[0], 0.0);
            assert!((o[1] - 2.0).abs() < 0.1, "{o:?}");
        }

        // No planning output at all, or a feature that is no plan quantity: clear errors.
        let m = gp_on(&pts, &["mpc_dvy"], &[vec![0.0; 40]]);
        let e = GpCompensation::new(m, "mpc.gp").err().unwrap().to_string();
        assert!(e.contains("mpc.gp") && e.contains("plan_dvy"), "{e}");
    }

    #[test]
    fn input_rates_are_central_differences_in_time() {
        // steer = 0.01 * s: d steer / dt = 0.01 * vx = 0.3 rad/s at 30 m/s (away from the
        // periodic wrap, where the ramp jumps).
        let pts: Vec<StagePoint> = (0..20)
            .map(|k| StagePoint {
                s_m: 5.0 * k as f64,
                x: [30.0, 0.0, 0.0, 0.0, 0.0],
                u: [0.01 * 5.0 * k as f64, 0.0],
            })
            .collect();
        let r = input_rates(&pts, 0);
        for v in &r[1..19] {
            assert!((v - 0.3).abs() < 1e-12, "{v}");
        }
    }
}
