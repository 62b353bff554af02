//! The closed loop of `pitwall drive`: the MPC against the high-fidelity plant, recorded.
//!
//! Input: track, vehicle file, plan, optional MPC GP and a [`DriveConfig`] (laps, seed, the
//! plant's effects). Output: a [`DriveOutcome`] with the lap times, the tracking errors, QP and
//! control-step timing, and the [`SimRun`] (recording for `sim::io::write_recording`, stop
//! reason).
//!
//! The car starts rolling on the plan at `s = 0` with the plan's state (pose, `vx`, `vy`,
//! yaw rate, steady tyre slip, the plan's inputs settled in the actuators), so lap 1 is a
//! flying lap. The controller runs at `run.control_rate_hz` (20 Hz) through the plant's
//! actuators, so the plant's control latency, steering lag and rate limit all act. Leaving the
//! track (or spinning, stalling) ends the run with [`crate::sim::StopReason`], whose message
//! says where; the recording up to there is kept. A completed run is recorded [`RUN_OUT_S`]
//! past the line, so that the last lap ingests as complete.
//!
//! Tracking errors (the paper's Table II): at every recorded sample, the absolute difference
//! between the car's true state (the truth channel; the measurement when truth is not
//! recorded) and the plan at the car's arc length, `|e_y - e_y,ref(s)|`, `|vx - vx,ref(s)|`,
//! `|e_psi - e_psi,ref(s)|`, with mean and standard deviation over the run.

use serde::Serialize;

use super::MpcError;
use super::controller::{MpcConfig, MpcController};
use crate::gp::GpModel;
use crate::plan::Plan;
use crate::sim::plant::sx;
use crate::sim::{
    self, Command, EffectsConfig, Plant, PlantConfig, RunConfig, SimRun, StopReason, wrap_angle,
};
use crate::track::Track;
use crate::vehicle::VehicleParams;

pub use super::controller::QpStats;

/// Settings of a closed-loop drive.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveConfig {
    /// Laps to drive (overrides `run.laps`).
    pub laps: u32,
    /// Seed of the plant's latency and noise draws (overrides `plant.seed`).
    pub seed: u64,
    /// The plant's effects (resolved against the vehicle inside).
    pub effects: EffectsConfig,
    /// The controller.
    pub mpc: MpcConfig,
    /// Rates, truth recording, stop conditions.
    pub run: RunConfig,
    /// Plant integration rate.
    pub plant: PlantConfig,
}

impl Default for DriveConfig {
    fn default() -> Self {
        Self {
            laps: 1,
            seed: 0,
            effects: EffectsConfig::real_car(),
            mpc: MpcConfig::default(),
            run: RunConfig::default(),
            plant: PlantConfig::default(),
        }
    }
}

/// Mean and standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Standard deviation (population).
    pub std: f64,
}

impl MeanStd {
    /// Of `values` (NaN for none).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let (mut n, mut sum, mut sq) = (0usize, 0.0, 0.0);
        for v in values {
            n += 1;
            sum += v;
            sq += v * v;
        }
        if n == 0 {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
            };
        }
        let mean = sum / n as f64;
        Self {
            mean,
            std: (sq / n as f64 - mean * mean).max(0.0).sqrt(),
        }
    }
}

/// Absolute tracking errors against the plan (the paper's Table II).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingStats {
    /// `|e_y - e_y,ref|` (m).
    pub e_y_m: MeanStd,
    /// `|vx - vx,ref|` (m/s).
    pub e_vx_mps: MeanStd,
    /// `|e_psi - e_psi,ref|` (rad).
    pub e_psi_rad: MeanStd,
    /// Largest `|e_y - e_y,ref|` (m).
    pub max_e_y_m: f64,
    /// Samples the statistics are over.
    pub samples: usize,
}

/// What a drive produced.
#[derive(Debug, Clone)]
pub struct DriveOutcome {
    /// Completed laps (s); lap 1 is a flying lap.
    pub lap_times_s: Vec<f64>,
    /// Absolute tracking errors against the plan.
    pub tracking: TrackingStats,
    /// QP solve statistics.
    pub qp: QpStats,
    /// Whole control step (estimate, reference, linearisation, GP, QP), ms.
    pub control_step_ms: MeanStd,
    /// Median and 99th percentile of the whole control step (ms).
    pub control_step_median_ms: f64,
    /// 99th percentile (nearest rank) of the whole control step (ms).
    pub control_step_p99_ms: f64,
    /// Largest track slack of an applied solution (m).
    pub max_slack_m: f64,
    /// Why the failed QPs failed.
    pub failure_kinds: super::controller::FailureCounts,
    /// The recording and why the run stopped.
    pub run: SimRun,
}

/// Drives `config.laps` laps of `track` with the MPC tracking `plan` (compensated by `gp`)
/// against the plant. `progress(done_m, total_m)` is called at every control step.
pub fn drive(
    track: &Track,
    vehicle: &VehicleParams,
    plan: &Plan,
    gp: Option<GpModel>,
    config: &DriveConfig,
    progress: &mut dyn FnMut(f64, f64),
) -> Result<DriveOutcome, MpcError> {
    let rate = config.run.control_rate_hz;
    if (rate * config.mpc.dt_s - 1.0).abs() > 1e-9 {
        return Err(MpcError::InvalidConfig {
            field: "control rate (--control-rate-hz)",
            value: rate,
            need: format!(
                "1 / dt of the MPC model ({} Hz for dt = {} s): the QP predicts in steps of the control period",
                1.0 / config.mpc.dt_s,
                config.mpc.dt_s
            ),
        });
    }
    let mut controller = MpcController::new(track, vehicle, plan, gp, &config.mpc)?;
    let plant_config = PlantConfig {
        seed: config.seed,
        ..config.plant
    };
    let mut plant = Plant::new(track, vehicle, &config.effects, &plant_config)?;
    start_on_plan(&mut plant, track, plan);
    let run_config = RunConfig {
        laps: config.laps,
        ..config.run.clone()
    };
    let max_time = run_config
        .max_time_s
        .unwrap_or(config.laps as f64 * track.length_m() / 5.0);
    controller.reserve_steps((max_time * rate).ceil() as usize + 2);
    let mut run = sim::run(&mut plant, &mut controller, &run_config, progress)?;
    // Statistics over the laps, not the run-out.
    let tracking = tracking_errors(track, plan, &run);
    let qp = controller.stats();
    if run.stop == StopReason::Completed {
        run_out(&mut plant, &mut controller, &run_config, &mut run);
    }
    let steps = controller.control_step_times_s();
    let (median, p99, _) = super::controller::quantiles_ms(steps);
    Ok(DriveOutcome {
        lap_times_s: run.lap_times_s.clone(),
        tracking,
        qp,
        control_step_ms: MeanStd::of(steps.iter().map(|t| t * 1e3)),
        control_step_median_ms: median,
        control_step_p99_ms: p99,
        max_slack_m: controller.max_slack_m(),
        failure_kinds: controller.failure_counts(),
        run,
    })
}

/// Time the car keeps driving after the last lap, recorded (s): the lap table keeps only laps
/// whose end it sees, and its 20 Hz resampling of a log that stops on the line falls a few
/// metres short of it.
pub const RUN_OUT_S: f64 = 1.0;

/// Drives [`RUN_OUT_S`] past the end of a completed run, recording as [`sim::run`] does (the
/// lap times and the stop reason stay those of the run).
fn run_out(
    plant: &mut Plant<'_>,
    controller: &mut MpcController,
    config: &RunConfig,
    run: &mut SimRun,
) {
    let rate = 1.0 / plant.dt_s();
    let n_ctrl = (rate / config.control_rate_hz).round() as u64;
    let n_state = (rate / config.state_rate_hz).round() as u64;
    let steps = (RUN_OUT_S * rate).round() as u64;
    let rec = &mut run.recording;
    for _ in 0..steps {
        let k = plant.steps();
        let t = plant.time_s();
        let ctrl_due = k.is_multiple_of(n_ctrl);
        let rec_due = k.is_multiple_of(n_state);
        if ctrl_due || rec_due {
            let meas = plant.measure();
            if rec_due {
                rec.state.push(meas);
            }
            if ctrl_due {
                let cmd = sim::Controller::control(controller, t, &meas);
                if !(cmd.steer_rad.is_finite() && cmd.accel_m_s2.is_finite()) {
                    return;
                }
                plant.issue(cmd);
                rec.control.push(sim::ControlRecord {
                    t_s: t,
                    steer_rad: cmd.steer_rad,
                    accel_m_s2: cmd.accel_m_s2,
                });
            }
        }
        if let Some(tr) = plant.step(rec_due && config.record_truth) {
            rec.truth.push(tr);
        }
        if plant.state().iter().any(|v| !v.is_finite()) {
            return;
        }
    }
}

/// Puts the car on the plan at `s = 0` in the plan's state, its inputs settled.
pub fn start_on_plan(plant: &mut Plant<'_>, track: &Track, plan: &Plan) {
    let p = plan.at_s(0.0);
    let cmd = Command {
        steer_rad: p.steer_rad,
        accel_m_s2: p.a_x_m_s2,
    };
    plant.place(0.0, p.e_y_m, p.vx_m_s, cmd);
    let mut st = *plant.state();
    st[sx::PSI] = wrap_angle(track.heading(0.0) + p.e_psi_rad);
    st[sx::VX] = p.vx_m_s;
    st[sx::VY] = p.vy_m_s;
    st[sx::R] = p.yaw_rate_rad_s;
    let delta = plant.actuators().road_wheel_rad();
    let slip = plant.chassis().steady_slip_rad(&st, delta);
    st[sx::ALPHA..sx::ALPHA + 4].copy_from_slice(&slip);
    plant.set_state(st);
}

/// Absolute errors of the run against the plan at the car's arc length.
pub fn tracking_errors(track: &Track, plan: &Plan, run: &SimRun) -> TrackingStats {
    let rec = &run.recording;
    // (e_y, vx, e_psi, s) per sample: the truth when recorded, else the measurement.
    let samples: Vec<[f64; 4]> = if rec.truth.is_empty() {
        rec.state
            .iter()
            .map(|m| [m.e_y_m, m.vx_m_s, m.e_psi_rad, m.s_m])
            .collect()
    } else {
        rec.truth
            .iter()
            .map(|t| [t.frenet.e_y, t.state[sx::VX], t.e_psi_rad, t.frenet.s])
            .collect()
    };
    let errs: Vec<[f64; 3]> = samples
        .iter()
        .map(|&[ey, vx, epsi, s]| {
            let p = plan.at_s(track.wrap_s(s));
            [
                (ey - p.e_y_m).abs(),
                (vx - p.vx_m_s).abs(),
                wrap_angle(epsi - p.e_psi_rad).abs(),
            ]
        })
        .collect();
    TrackingStats {
        e_y_m: MeanStd::of(errs.iter().map(|e| e[0])),
        e_vx_mps: MeanStd::of(errs.iter().map(|e| e[1])),
        e_psi_rad: MeanStd::of(errs.iter().map(|e| e[2])),
        max_e_y_m: errs.iter().map(|e| e[0]).fold(0.0, f64::max),
        samples: errs.len(),
    }
}
