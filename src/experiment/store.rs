//! The output folder: where each artefact of an experiment lives, and the per-iteration
//! metrics file that marks an iteration as finished (the only file `--resume` trusts).
//!
//! ```text
//! <out>/experiment.json                  header + settings (checked on --resume)
//! <out>/curvature_plan.parquet           iteration 0's plan (all trials)
//! <out>/nominal_time_plan.parquet        every method's start (converged, nominal model)
//! <out>/trial<t>/it00/{laps.parquet, metrics.json}            shared iteration 0
//! <out>/trial<t>/shared_it01/gp_{plan,mpc}.json               fits on iteration 0 only
//! <out>/trial<t>/<method>/it<ii>/{plan.parquet, laps.parquet, gp_plan.json, gp_mpc.json,
//!                                 metrics.json}
//! <out>/summary.json, table2.{md,csv}, fig4_*.{png,svg,json}, fig5_*, verdict.md
//! ```
//!
//! `metrics.json` is written last, after every other file of its iteration, each atomically:
//! an iteration with a metrics file is complete; one without is redone from scratch.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{ExperimentError, GpKind, Method};
use crate::artefact::{self, Header};
use crate::gp::Hyperparameters;

/// Schema of `metrics.json`.
pub const METRICS_SCHEMA: &str = "pitwall.experiment.iteration";
/// Its version.
pub const METRICS_VERSION: u32 = 1;
/// Schema of `experiment.json`.
pub const MANIFEST_SCHEMA: &str = "pitwall.experiment";
/// Its version.
pub const MANIFEST_VERSION: u32 = 1;

/// Paths of an output folder.
#[derive(Debug, Clone)]
pub struct Store {
    /// The folder.
    pub root: PathBuf,
}

impl Store {
    /// The folder `root`.
    pub fn new(root: &Path) -> Self {
        Self {
            root: root.to_path_buf(),
        }
    }

    /// `experiment.json`.
    pub fn manifest(&self) -> PathBuf {
        self.root.join("experiment.json")
    }

    /// The curvature-optimal plan.
    pub fn curvature_plan(&self) -> PathBuf {
        self.root.join("curvature_plan.parquet")
    }

    /// The nominal time-optimal plan.
    pub fn nominal_plan(&self) -> PathBuf {
        self.root.join("nominal_time_plan.parquet")
    }

    /// Folder of one iteration (`it00` is shared by the methods of a trial).
    pub fn iteration_dir(&self, trial: usize, method: Option<Method>, iteration: usize) -> PathBuf {
        let t = self.root.join(format!("trial{trial}"));
        match (iteration, method) {
            (0, _) | (_, None) => t.join("it00"),
            (i, Some(m)) => t.join(m.slug()).join(format!("it{i:02}")),
        }
    }

    /// The iteration-1 fits of one GP kind (data: iteration 0 only), shared by the methods.
    pub fn shared_gp(&self, trial: usize, kind: GpKind) -> PathBuf {
        self.root
            .join(format!("trial{trial}"))
            .join("shared_it01")
            .join(format!("gp_{}.json", kind.name()))
    }

    /// The GP of `kind` used in an iteration.
    pub fn gp(&self, trial: usize, method: Method, iteration: usize, kind: GpKind) -> PathBuf {
        self.iteration_dir(trial, Some(method), iteration)
            .join(format!("gp_{}.json", kind.name()))
    }

    /// The plan an iteration drove (`None` for iteration 0: the curvature plan).
    pub fn plan(&self, trial: usize, method: Method, iteration: usize) -> PathBuf {
        if iteration == 0 {
            return self.curvature_plan();
        }
        self.iteration_dir(trial, Some(method), iteration)
            .join("plan.parquet")
    }

    /// The lap table of an iteration's lap.
    pub fn laps(&self, trial: usize, method: Method, iteration: usize) -> PathBuf {
        self.iteration_dir(trial, Some(method), iteration)
            .join("laps.parquet")
    }

    /// The metrics of an iteration.
    pub fn metrics(&self, trial: usize, method: Method, iteration: usize) -> PathBuf {
        self.iteration_dir(trial, Some(method), iteration)
            .join("metrics.json")
    }

    /// `path` relative to the folder, for messages and metrics.
    pub fn relative(&self, path: &Path) -> String {
        path.strip_prefix(&self.root)
            .unwrap_or(path)
            .display()
            .to_string()
    }
}

/// Mean and standard deviation of a quantity over a lap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
}

/// Tracking errors of a lap against its plan (absolute values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tracking {
    /// Lateral error (m).
    pub e_y_m: Stat,
    /// Longitudinal speed error (m/s).
    pub e_vx_m_s: Stat,
    /// Heading error (rad).
    pub e_psi_rad: Stat,
}

/// How a GP used in an iteration was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GpFitInfo {
    /// The GP file (relative to the output folder).
    pub file: String,
    /// Iterations whose laps it was fitted on.
    pub data_iterations: Vec<usize>,
    /// Lap tables of those laps (relative).
    pub data_sources: Vec<String>,
    /// Rows per lap.
    pub data_rows_per_lap: Vec<usize>,
    /// Training rows (all of the data: the posterior conditions on every point).
    pub n_train: usize,
    /// Rows the hyperparameters were tuned on.
    pub n_hyper: usize,
    /// Whether the hyperparameter search started from the previous iteration's.
    pub warm_started: bool,
    /// Whether the fit is the shared iteration-1 fit (iteration 0's data only).
    pub shared: bool,
    /// Hyperparameters per output (data units).
    pub hyperparameters: Vec<Hyperparameters>,
    /// Wall time of the fit (s; 0 when the shared fit was reused).
    pub fit_seconds: f64,
    /// Of which the hyperparameter searches (s; absent in metrics of older runs: 0).
    #[serde(default)]
    pub hyper_seconds: f64,
    /// Of which the posteriors on all points (s).
    #[serde(default)]
    pub posterior_seconds: f64,
    /// Log-likelihood evaluations of the hyperparameter searches, all outputs.
    #[serde(default)]
    pub hyper_evaluations: usize,
    /// The hyperparameter search of each output (stages, runs, evaluations and how each
    /// ended); empty when the shared fit was reused.
    #[serde(default)]
    pub searches: Vec<crate::gp::HyperReport>,
    /// The posterior build of each output (solver, CG iterations, seconds); empty when the
    /// shared fit was reused.
    #[serde(default)]
    pub posteriors: Vec<crate::gp::PosteriorReport>,
}

/// Mean absolute model error of one output on an iteration's lap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OutputError {
    /// Nominal model: mean |y|.
    pub nominal: f64,
    /// With the iteration's GP (fitted on earlier laps only): mean |y - mu(z)|; `None` when
    /// the method has no GP of this kind.
    pub with_gp: Option<f64>,
}

/// Model errors of one model (planning or MPC) on an iteration's lap.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelError {
    /// `dvy` (m/s^2 for planning, m/s per step for the MPC).
    pub dvy: OutputError,
    /// `dyaw_rate` (rad/s^2 for planning, rad/s per step for the MPC).
    pub dyaw_rate: OutputError,
}

/// Wall time per stage (s).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Seconds {
    /// Planning.
    pub plan_s: f64,
    /// Driving the lap (MPC + plant).
    pub drive_s: f64,
    /// GP fits.
    pub gp_fit_s: f64,
    /// Ingest and residuals.
    pub data_s: f64,
}

/// Everything an iteration measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Trial (0-based).
    pub trial: usize,
    /// Method (`None`: the shared iteration 0).
    pub method: Option<Method>,
    /// Iteration.
    pub iteration: usize,
    /// Plant seed.
    pub plant_seed: u64,
    /// The plan driven (relative path).
    pub plan_file: String,
    /// Planned lap time (s).
    pub planned_lap_time_s: f64,
    /// Planner status of the step (`not_solved` for the curvature plan).
    pub plan_status: String,
    /// Whether a complete lap was driven.
    pub completed: bool,
    /// Why the run stopped.
    pub stop: String,
    /// Closed-loop lap time (s; the first complete lap).
    pub closed_loop_lap_time_s: Option<f64>,
    /// Closed-loop minus planned lap time (s).
    pub lap_time_difference_s: Option<f64>,
    /// Tracking errors (over the recorded run).
    pub tracking: Option<Tracking>,
    /// MPC QP statistics and control-step time (as the drive reported them).
    pub mpc: serde_json::Value,
    /// The lap table of the lap (relative; `None` when nothing could be ingested).
    pub laps_file: Option<String>,
    /// GP rows of the lap.
    pub lap_rows: usize,
    /// The planning GP used.
    pub gp_plan: Option<GpFitInfo>,
    /// The MPC GP used.
    pub gp_mpc: Option<GpFitInfo>,
    /// Planning-model error on this lap.
    pub plan_model_error: Option<ModelError>,
    /// MPC-model error on this lap.
    pub mpc_model_error: Option<ModelError>,
    /// Wall time per stage.
    pub seconds: Seconds,
    /// Warnings of the stages.
    pub warnings: Vec<String>,
}

/// Writes `metrics` (last file of its iteration).
pub fn write_metrics(
    path: &Path,
    metrics: &IterationMetrics,
    config: &serde_json::Value,
) -> Result<(), ExperimentError> {
    let header = Header::new(METRICS_SCHEMA, METRICS_VERSION).with_config(config);
    artefact::write_json(path, &header, metrics)?;
    Ok(())
}

/// Reads a metrics file.
pub fn read_metrics(path: &Path) -> Result<IterationMetrics, ExperimentError> {
    let (_, m) = artefact::read_json(path, METRICS_SCHEMA, METRICS_VERSION)?;
    Ok(m)
}

/// The manifest body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Track name.
    pub track: String,
    /// Track length (m).
    pub track_length_m: f64,
    /// The vehicle as run (JSON of the parameter file).
    pub vehicle: serde_json::Value,
    /// The plant's effects.
    pub effects: serde_json::Value,
    /// [`super::ExperimentConfig::fingerprint`].
    pub settings: serde_json::Value,
    /// Methods, iterations and trials of the last run into this folder.
    pub methods: Vec<Method>,
    /// Iterations.
    pub iterations: usize,
    /// Trials.
    pub trials: usize,
}

/// Reads a manifest.
pub fn read_manifest(path: &Path) -> Result<Manifest, ExperimentError> {
    let (_, m) = artefact::read_json(path, MANIFEST_SCHEMA, MANIFEST_VERSION)?;
    Ok(m)
}

/// Writes a manifest.
pub fn write_manifest(
    path: &Path,
    manifest: &Manifest,
    inputs: &[PathBuf],
) -> Result<(), ExperimentError> {
    let header = Header::new(MANIFEST_SCHEMA, MANIFEST_VERSION).with_inputs(inputs);
    artefact::write_json(path, &header, manifest)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_separate_trials_methods_and_iterations() {
        let s = Store::new(Path::new("/o"));
        assert_eq!(
            s.laps(1, Method::DoubleGpr, 3),
            PathBuf::from("/o/trial1/double-gpr/it03/laps.parquet")
        );
        // Iteration 0 is shared by every method of a trial.
        assert_eq!(s.laps(1, Method::NonGpr, 0), s.laps(1, Method::GprPlan, 0));
        assert_eq!(s.plan(0, Method::GprMpc, 0), s.curvature_plan());
        assert_eq!(
            s.relative(&s.gp(0, Method::GprMpc, 2, GpKind::Mpc)),
            "trial0/gpr-mpc/it02/gp_mpc.json"
        );
    }
}
