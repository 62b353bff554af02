//! The paper's iterative experiment (Su et al., Section IV-E and V, Fig. 3-5, Table II):
//! Non-GPR, GPR-Plan, GPR-MPC and Double-GPR, each iterating plan -> drive -> refit.
//!
//! **Owns.** The orchestration of the stages (plan, mpc/drive, log ingest, residuals, gp) over
//! iterations, methods and trials; the per-iteration artefacts under the output folder; and
//! the reports (Table II, Fig. 4, Fig. 5, the verdict).
//!
//! **Input.** A track, a vehicle file (the nominal model), the plant's effects (the mismatch
//! the GPs learn) and an [`ExperimentConfig`]. **Output.** A folder (see [`store`]) with, per
//! trial, the shared iteration 0 and, per method and iteration, the plan (Parquet), the driven
//! lap's lap table (Parquet), the GP files used (JSON) and the metrics (JSON); plus
//! `summary.json`, `table2.md`/`table2.csv`, `fig4_*`, `fig5_*` and `verdict.md`
//! ([`report`]). Every figure can be re-rendered from the metrics alone.
//!
//! ## The iteration (Fig. 3)
//! Iteration 0 (shared by all methods of a trial, as in the paper): the curvature-optimal
//! plan tracked by the nominal MPC. Each method starts from the nominal time-optimal plan
//! (solved once to convergence from the curvature plan; it does not depend on the plant seed)
//! and at every iteration `i >= 1`:
//!
//! 1. fits its GPs on its data set $\mathcal D^{i-1} = [\mathcal D_0; \dots; \mathcal D_{i-1}]$
//!    (eq. 16): laps of iteration 0 and of its own iterations `1..i-1`, nothing of another
//!    method. Hyperparameters by marginal likelihood on a seeded random subset of at most
//!    `gp.max_hyper` (4000) points, warm-started from the previous iteration's (the first fit
//!    searches from the default and random starts); the seed is the same for every iteration
//!    of a trial and GP kind, so each refit's subset keeps most of the previous one's points
//!    and only the new lap's share is new. The posterior on all points. The
//!    planning GP (outputs `plan_dvy`, `plan_dyaw_rate`) for GPR-Plan and Double-GPR, the MPC
//!    GP (`mpc_dvy`, `mpc_dyaw_rate`) for GPR-MPC and Double-GPR; Non-GPR fits none. The
//!    iteration-1 fits see only iteration 0, so they are fitted once per trial and shared;
//! 2. plans: one SQP step of the time-optimal planner warm-started from its last plan
//!    (the paper's single-step update), with the planning GP held constant along the start
//!    trajectory (eq. 10), or the nominal model;
//! 3. drives one flying lap with the MPC (with its GP or nominal) on the plant;
//! 4. appends the lap (ingested at 20 Hz, residuals of eqs. 11 and 15) to its data.
//!
//! Features (fixed, the paper's Section V-B): $z = [v_y, \dot\psi, \delta]$
//! (`vy, yaw_rate, steer`), for both GPs.
//!
//! Trials differ only in the plant's seed (latency and sensor-noise draws); within a trial,
//! iteration `i` of every method uses the same seed (common random numbers). Nothing is tuned
//! per method.

pub mod data;
mod error;
pub mod report;
pub mod run;
pub mod store;
pub mod summary;

use serde::{Deserialize, Serialize};

pub use error::ExperimentError;
pub use run::{Event, Experiment, RunOutcome, StageSeconds};
pub use summary::{MethodRow, Summary};

use crate::gp::GpConfig;
use crate::log::ProcessConfig;
use crate::plan::PlanConfig;
use crate::residual::ResidualConfig;

/// The four methods of the paper's comparison.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Nominal planning and nominal MPC.
    NonGpr,
    /// GP-compensated planning, nominal MPC.
    GprPlan,
    /// Nominal planning, GP-compensated MPC.
    GprMpc,
    /// GP compensation in both (the paper's method).
    DoubleGpr,
}

impl Method {
    /// All four, in the paper's Table II order.
    pub const ALL: [Method; 4] = [
        Method::NonGpr,
        Method::GprMpc,
        Method::GprPlan,
        Method::DoubleGpr,
    ];

    /// The paper's name (`Non-GPR`, `GPR-MPC`, `GPR-Plan`, `Double-GPR`).
    pub fn paper_name(self) -> &'static str {
        match self {
            Method::NonGpr => "Non-GPR",
            Method::GprPlan => "GPR-Plan",
            Method::GprMpc => "GPR-MPC",
            Method::DoubleGpr => "Double-GPR",
        }
    }

    /// The CLI and folder name (`non-gpr`, ...).
    pub fn slug(self) -> &'static str {
        match self {
            Method::NonGpr => "non-gpr",
            Method::GprPlan => "gpr-plan",
            Method::GprMpc => "gpr-mpc",
            Method::DoubleGpr => "double-gpr",
        }
    }

    /// Whether the planner uses a GP.
    pub fn plan_gp(self) -> bool {
        matches!(self, Method::GprPlan | Method::DoubleGpr)
    }

    /// Whether the MPC uses a GP.
    pub fn mpc_gp(self) -> bool {
        matches!(self, Method::GprMpc | Method::DoubleGpr)
    }
}

/// Which GP: the planning model's or the MPC model's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpKind {
    /// Continuous-time residual of the planning model (`plan_dvy`, `plan_dyaw_rate`).
    Plan,
    /// One-step residual of the MPC's linearised model (`mpc_dvy`, `mpc_dyaw_rate`).
    Mpc,
}

impl GpKind {
    /// Output names of this GP (residual-table columns).
    pub fn outputs(self) -> [&'static str; 2] {
        match self {
            GpKind::Plan => ["plan_dvy", "plan_dyaw_rate"],
            GpKind::Mpc => ["mpc_dvy", "mpc_dyaw_rate"],
        }
    }

    /// `plan` or `mpc`.
    pub fn name(self) -> &'static str {
        match self {
            GpKind::Plan => "plan",
            GpKind::Mpc => "mpc",
        }
    }
}

/// The paper's feature vector $z = [v_y, \dot\psi, \delta]$ (Section V-B).
pub const PAPER_FEATURES: [&str; 3] = ["vy", "yaw_rate", "steer"];

/// Named sets of defaults.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// 3 iterations, 1 trial, Non-GPR and Double-GPR: the README's main job and CI.
    Quick,
    /// The paper's 10 iterations x 3 trials x 4 methods.
    Paper,
}

impl Preset {
    /// (methods, iterations, trials) of the preset.
    pub fn defaults(self) -> (Vec<Method>, usize, usize) {
        match self {
            Preset::Quick => (vec![Method::NonGpr, Method::DoubleGpr], 3, 1),
            Preset::Paper => (Method::ALL.to_vec(), 10, 3),
        }
    }
}

/// Friction circle of every plan of the experiment (iteration 0, the nominal time-optimal
/// plan and every GP step), as a fraction of the nominal `min(mu) g`; the same for all methods.
///
/// Measured on the built-in circuit against the real car (data/effects/default.toml, seeds
/// 0-2), nominal MPC with the bound [`EXPERIMENT_MPC_GRIP`]: the nominal time-optimal plan at
/// 0.6 (101.0 s) is driven on every seed (103.7-103.8 s); at 0.7 (96.2 s) and 0.8 (92.6 s) the
/// car leaves the track on every seed (braking into the hairpin at s ~ 1200 m or the bend at
/// s ~ 2190 m). The nominal model overestimates the real car's grip where it matters: combined
/// braking and cornering (friction ellipse, rear-biased brakes with pitch transfer), traction
/// on the rear axle alone, and the load sensitivity of the loaded tyres. The paper's Non-GPR
/// laps are about 1 s off its plan; a plan the car cannot drive at all gives no laps to learn
/// from.
pub const EXPERIMENT_PLAN_GRIP: f64 = 0.6;

/// Friction circle of the experiment's MPC (all methods): at 0.8 the 0.6 plan is driven with
/// no QP failure on seeds 0-2 (at 1.0: 5-12 failures per lap; without the bound the car leaves
/// the track at s ~ 2195 m on every seed).
pub const EXPERIMENT_MPC_GRIP: f64 = 0.8;

/// Settings of an experiment.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentConfig {
    /// Methods compared (run in this order).
    pub methods: Vec<Method>,
    /// GP iterations after the shared iteration 0 (10 in the paper).
    pub iterations: usize,
    /// Trials (3 in the paper); trial `t` uses plant seeds derived from `seed` and `t`.
    pub trials: usize,
    /// Base seed of the plant draws and the GP subsets.
    pub seed: u64,
    /// GP features (residual-table names); default [`PAPER_FEATURES`].
    pub features: Vec<String>,
    /// GP settings (`max_hyper` 4000, the paper's; the seed is set per fit).
    pub gp: GpConfig,
    /// Planner settings.
    pub plan: PlanConfig,
    /// Residual targets (MPC step 0.05 s).
    pub residual: ResidualConfig,
    /// Lap-table processing of each driven lap (20 Hz).
    pub process: ProcessConfig,
    /// Plant integration rate (Hz).
    pub plant_rate_hz: f64,
    /// Wall-clock budget of one MPC QP before the controller falls back (s); `None` (the
    /// default): no budget, so that the results do not depend on the load of the machine
    /// (the 2 cores are shared) and a resumed run reproduces an uninterrupted one. The QP
    /// times are still measured and reported per lap.
    pub mpc_qp_budget_s: Option<f64>,
    /// Combined-acceleration bound of the MPC as a fraction of `min(mu) g`
    /// ([`crate::mpc::MpcConfig::friction_circle`]); default [`EXPERIMENT_MPC_GRIP`].
    pub mpc_friction_circle: Option<f64>,
    /// Worker threads of the parallel numerics (GP fits and predictions); `None`: rayon's
    /// default (all cores). With 1 the run is bitwise reproducible: rayon's adaptive splits
    /// make parallel float sums differ in the last bits between runs, which the closed loop
    /// amplifies to ~1e-6 relative by the next lap. Not part of the resume check.
    pub threads: Option<usize>,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        let (methods, iterations, trials) = Preset::Paper.defaults();
        Self {
            methods,
            iterations,
            trials,
            seed: 0,
            features: PAPER_FEATURES.iter().map(|s| s.to_string()).collect(),
            gp: GpConfig::default(),
            plan: PlanConfig {
                friction_circle: Some(EXPERIMENT_PLAN_GRIP),
                ..PlanConfig::default()
            },
            residual: ResidualConfig::default(),
            process: ProcessConfig {
                // A lap that ends off the track is still data (the paper's GPR-Plan laps).
                allow_partial: true,
                ..Default::default()
            },
            plant_rate_hz: 500.0,
            mpc_qp_budget_s: None,
            mpc_friction_circle: Some(EXPERIMENT_MPC_GRIP),
            threads: None,
        }
    }
}

impl ExperimentConfig {
    /// Checks the settings; the error names the setting and the fix.
    pub fn validate(&self) -> Result<(), ExperimentError> {
        let bad = |field: &'static str, value: String, need: &str| {
            Err(ExperimentError::BadConfig {
                field,
                value,
                need: need.into(),
            })
        };
        if self.methods.is_empty() {
            return bad(
                "methods",
                String::new(),
                "name at least one of non-gpr, gpr-plan, gpr-mpc, double-gpr",
            );
        }
        let mut seen = self.methods.clone();
        seen.sort();
        seen.dedup();
        if seen.len() != self.methods.len() {
            return bad(
                "methods",
                format!("{:?}", self.methods),
                "name each method once",
            );
        }
        if self.iterations == 0 || self.iterations > 100 {
            return bad(
                "iterations",
                self.iterations.to_string(),
                "pass 1..=100 GP iterations after iteration 0",
            );
        }
        if self.trials == 0 || self.trials > 100 {
            return bad("trials", self.trials.to_string(), "pass 1..=100 trials");
        }
        if self.features.is_empty() {
            return bad("features", String::new(), "name at least one GP feature");
        }
        for f in &self.features {
            let probe = crate::plan::StagePoint::default();
            if crate::plan::compensation::feature_value(f, &probe).is_none() {
                return bad(
                    "features",
                    f.clone(),
                    "use plan quantities: vx, vy, yaw_rate, e_psi, e_y, steer, accel_cmd",
                );
            }
        }
        if self.threads == Some(0) {
            return bad(
                "threads",
                "0".into(),
                "pass at least 1 thread, or leave it out",
            );
        }
        if let Some(b) = self.mpc_qp_budget_s
            && !(b.is_finite() && b > 0.0)
        {
            return bad(
                "mpc-qp-budget",
                b.to_string(),
                "pass a positive number of seconds, or none for no budget",
            );
        }
        if let Some(f) = self.mpc_friction_circle
            && !(f.is_finite() && f > 0.0 && f <= 2.0)
        {
            return bad(
                "mpc-friction-circle",
                f.to_string(),
                "pass a fraction of mu g in (0, 2]",
            );
        }
        self.gp.validate().map_err(|e| ExperimentError::BadConfig {
            field: "gp",
            value: String::new(),
            need: e.to_string(),
        })?;
        self.plan.validate()?;
        self.residual.validate()?;
        self.process.validate()?;
        Ok(())
    }

    /// The settings that must match for `--resume` (everything but the methods, the number
    /// of iterations and trials, which a resumed run may extend).
    pub fn fingerprint(&self) -> serde_json::Value {
        serde_json::json!({
            "seed": self.seed,
            "features": self.features,
            "gp": self.gp,
            "plan": self.plan,
            "residual": self.residual,
            "process": self.process,
            "plant_rate_hz": self.plant_rate_hz,
            "mpc_qp_budget_s": self.mpc_qp_budget_s,
            "mpc_friction_circle": self.mpc_friction_circle,
        })
    }

    /// A stored fingerprint with the GP settings added since it was written filled in with
    /// their defaults, so that `--resume` compares like with like. Only `gp` needs it:
    /// [`GpConfig`] reads with `serde(default)` because it gains solver settings (such as
    /// `cg_store_gib`, which changes speed, not results beyond the CG tolerance). A `gp`
    /// that does not read as a [`GpConfig`] is left as it is, so the comparison fails.
    pub fn fingerprint_with_defaults(stored: &serde_json::Value) -> serde_json::Value {
        let mut v = stored.clone();
        if let Some(gp) = v.get_mut("gp")
            && let Ok(c) = serde_json::from_value::<GpConfig>(gp.clone())
            && let Ok(filled) = serde_json::to_value(c)
        {
            *gp = filled;
        }
        v
    }
}

/// Mean and population standard deviation of the finite values (NaN when there are none).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if f.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = f.len() as f64;
    let m = f.iter().sum::<f64>() / n;
    let var = f.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
    (m, var.sqrt())
}

#[cfg(test)]
mod tests;
