//! TEMPORARY stand-in for `crate::mpc::{controller, drive}` (issue 7, branch `drive`) with
//! the signatures of `CONTRACT_drive.md`, so that the experiment compiles and runs before the
//! MPC lands. It drives the plant with the baseline driver (which does not follow the plan)
//! and measures tracking errors against the plan. Deleted when `drive` is merged.

use serde::Serialize;

use crate::gp::GpModel;
use crate::plan::Plan;
use crate::sim::{self, BaselineConfig, EffectsConfig, PlantConfig, RunConfig, SimRun};
use crate::track::Track;
use crate::vehicle::VehicleParams;

/// MPC settings (stand-in).
#[derive(Debug, Clone, PartialEq)]
pub struct MpcConfig {
    /// Horizon (steps).
    pub horizon: usize,
    /// Step (s).
    pub dt_s: f64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon: 30,
            dt_s: 0.05,
        }
    }
}

/// Closed-loop settings.
#[derive(Debug, Clone)]
pub struct DriveConfig {
    /// Laps.
    pub laps: u32,
    /// Plant seed.
    pub seed: u64,
    /// Plant effects.
    pub effects: EffectsConfig,
    /// MPC.
    pub mpc: MpcConfig,
    /// Run.
    pub run: RunConfig,
    /// Plant.
    pub plant: PlantConfig,
}

/// Mean and standard deviation.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
}

/// Tracking errors.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TrackingStats {
    /// |e_y - e_y,ref| (m).
    pub e_y_m: MeanStd,
    /// |vx - vx,ref| (m/s).
    pub e_vx_mps: MeanStd,
    /// |e_psi - e_psi,ref| (rad).
    pub e_psi_rad: MeanStd,
}

/// QP statistics.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct QpStats {
    /// Median solve (ms).
    pub median_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
    /// Slowest (ms).
    pub max_ms: f64,
    /// Steps with an active slack.
    pub slack_active_steps: usize,
    /// Failed solves.
    pub failures: usize,
}

/// A closed-loop run.
pub struct DriveOutcome {
    /// Completed lap times (s).
    pub lap_times_s: Vec<f64>,
    /// Tracking errors.
    pub tracking: TrackingStats,
    /// QP statistics.
    pub qp: QpStats,
    /// Control step (ms).
    pub control_step_ms: MeanStd,
    /// The recording.
    pub run: SimRun,
}

/// Stand-in error.
#[derive(Debug)]
pub struct MpcError(pub String);

impl std::fmt::Display for MpcError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn mean_std(v: &[f64]) -> MeanStd {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    MeanStd {
        mean,
        std: var.sqrt(),
    }
}

/// Stand-in closed loop: the baseline driver, errors measured against `plan`.
pub fn drive(
    track: &Track,
    vehicle: &VehicleParams,
    plan: &Plan,
    _gp: Option<GpModel>,
    config: &DriveConfig,
    progress: &mut dyn FnMut(f64, f64),
) -> Result<DriveOutcome, MpcError> {
    let cfg = BaselineConfig {
        plant: config.plant,
        run: config.run.clone(),
        driver: Default::default(),
    };
    let run = sim::run_baseline(track, vehicle, &config.effects, &cfg, progress)
        .map_err(|e| MpcError(e.to_string()))?;
    let (mut ey, mut evx, mut epsi) = (Vec::new(), Vec::new(), Vec::new());
    for m in &run.recording.state {
        let p = plan.at_s(m.s_m);
        ey.push((m.e_y_m - p.e_y_m).abs());
        evx.push((m.vx_m_s - p.vx_m_s).abs());
        epsi.push((m.e_psi_rad - p.e_psi_rad).abs());
    }
    Ok(DriveOutcome {
        lap_times_s: run.lap_times_s.clone(),
        tracking: TrackingStats {
            e_y_m: mean_std(&ey),
            e_vx_mps: mean_std(&evx),
            e_psi_rad: mean_std(&epsi),
        },
        qp: QpStats::default(),
        control_step_ms: MeanStd {
            mean: 0.0,
            std: 0.0,
        },
        run,
    })
}
