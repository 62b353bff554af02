//! The closed loop: a [`Plant`], any [`Controller`], lap counting, stop conditions and the
//! [`Recording`].
//!
//! Timing: plant steps `k` at `t = k / rate`. At a step where the controller is due (every
//! `rate / control_rate` steps) the sensors are read, the controller answers, and its command
//! is issued (it reaches the car after the latency); at a step where a record is due (every
//! `rate / state_rate` steps) the same measurement goes to `/vehicle/state` and the true state
//! (with the inputs acting from then on) to the truth channel. Control records are the commands
//! as issued, stamped with the issue time: what the controller asked for, which is not the
//! road-wheel angle when latency, steering lag or offset act (the truth channel has that one).
//!
//! Laps: progress `s_total` is the unwrapped arc length from the start; lap `k` ends when
//! `s_total` crosses `k L` (time interpolated within the step). The run stops, never panicking,
//! when the laps are done, the car leaves the track (its CoG more than `off_track_margin_m`
//! beyond an edge: by default half the track width, i.e. all four wheels off), spins (heading
//! error beyond 90 degrees), stalls (below 1 m/s), diverges (a non-finite state or command), or
//! the time limit passes. The recording up to that point is kept.

use super::SimError;
use super::actuators::Command;
use super::plant::{Plant, Truth, sx};
use super::sensors::Measurement;

/// Anything that drives the car: the baseline driver, the MPC.
pub trait Controller {
    /// The command for measurement `measurement` taken at time `t_s`.
    fn control(&mut self, t_s: f64, measurement: &Measurement) -> Command;
}

/// One `/vehicle/control` record: a command as issued.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct ControlRecord {
    /// Issue time (s).
    pub t_s: f64,
    /// Commanded road-wheel angle (rad).
    pub steer_rad: f64,
    /// Commanded acceleration (m/s^2).
    pub accel_m_s2: f64,
}

/// What a run recorded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recording {
    /// Measurements at the state rate (`/vehicle/state`).
    pub state: Vec<Measurement>,
    /// Commands at the controller rate (`/vehicle/control`).
    pub control: Vec<ControlRecord>,
    /// True states at the state rate (`/pitwall/truth`), empty unless asked for.
    pub truth: Vec<Truth>,
}

/// Settings of a closed-loop run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunConfig {
    /// Laps to drive.
    pub laps: u32,
    /// Controller rate (Hz); must divide the plant rate.
    pub control_rate_hz: f64,
    /// Rate of `/vehicle/state` and truth records (Hz); must divide the plant rate.
    pub state_rate_hz: f64,
    /// Record the truth channel.
    pub record_truth: bool,
    /// How far the CoG may be beyond an edge before the car counts as off the track (m);
    /// `None`: half the vehicle's track width (all four wheels off).
    pub off_track_margin_m: Option<f64>,
    /// Stop after this much simulated time (s); `None`: laps x length / 5 m/s.
    pub max_time_s: Option<f64>,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            laps: 1,
            control_rate_hz: 20.0,
            state_rate_hz: 100.0,
            record_truth: true,
            off_track_margin_m: None,
            max_time_s: None,
        }
    }
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum StopReason {
    /// All laps done.
    Completed,
    /// The car left the track.
    OffTrack {
        /// Time (s).
        t_s: f64,
        /// Where (m).
        s_m: f64,
        /// Lateral offset of the CoG (m).
        e_y_m: f64,
    },
    /// The car turned more than 90 degrees away from the track direction.
    Spun {
        /// Time (s).
        t_s: f64,
        /// Where (m).
        s_m: f64,
    },
    /// The car fell below 1 m/s.
    Stalled {
        /// Time (s).
        t_s: f64,
        /// Where (m).
        s_m: f64,
    },
    /// The state or the command became NaN or infinite.
    Diverged {
        /// Time (s).
        t_s: f64,
    },
    /// The time limit passed.
    TimeLimit {
        /// Time (s).
        t_s: f64,
    },
}

/// Most laps one recording holds (it is kept in memory until written).
pub const MAX_LAPS: u32 = 500;

impl StopReason {
    /// A one-line explanation.
    pub fn message(&self) -> String {
        match *self {
            Self::Completed => "all laps completed".into(),
            Self::OffTrack { t_s, s_m, e_y_m } => format!(
                "the car left the track at t = {t_s:.2} s, s = {s_m:.0} m (e_y = {e_y_m:.2} m); the log holds the run up to there"
            ),
            Self::Spun { t_s, s_m } => format!(
                "the car spun at t = {t_s:.2} s, s = {s_m:.0} m; the log holds the run up to there"
            ),
            Self::Stalled { t_s, s_m } => format!(
                "the car stopped at t = {t_s:.2} s, s = {s_m:.0} m; the log holds the run up to there"
            ),
            Self::Diverged { t_s } => format!(
                "the state or the controller's command became non-finite at t = {t_s:.2} s; the log holds the run up to there"
            ),
            Self::TimeLimit { t_s } => {
                format!("time limit reached at t = {t_s:.1} s before the laps were done")
            }
        }
    }
}

/// The outcome of a run.
#[derive(Debug, Clone)]
pub struct SimRun {
    /// What was recorded.
    pub recording: Recording,
    /// Times of completed laps (s).
    pub lap_times_s: Vec<f64>,
    /// Why the run ended.
    pub stop: StopReason,
    /// Largest |e_y| of the true CoG (m).
    pub max_abs_e_y_m: f64,
    /// Smallest distance of the true CoG inside the nearer edge (m; negative: beyond it).
    pub min_edge_margin_m: f64,
    /// Progress along the track (m).
    pub distance_m: f64,
    /// Simulated time (s).
    pub sim_time_s: f64,
}

fn steps_per(plant_rate: f64, rate: f64, field: &str) -> Result<u64, SimError> {
    let n = plant_rate / rate;
    if !(rate.is_finite() && rate > 0.0) || n < 1.0 || (n - n.round()).abs() > 1e-9 * n {
        return Err(SimError::InvalidConfig {
            field: field.into(),
            value: rate,
            need: format!("a positive rate that divides the plant rate {plant_rate} Hz"),
        });
    }
    Ok(n.round() as u64)
}

/// Drives `plant` (placed where the run starts) with `controller` for `config.laps` laps.
/// `progress(done_m, total_m)` is called at every controller step.
pub fn run(
    plant: &mut Plant<'_>,
    controller: &mut dyn Controller,
    config: &RunConfig,
    progress: &mut dyn FnMut(f64, f64),
) -> Result<SimRun, SimError> {
    let rate = 1.0 / plant.dt_s();
    let n_ctrl = steps_per(
        rate,
        config.control_rate_hz,
        "control rate (--control-rate-hz)",
    )?;
    let n_state = steps_per(rate, config.state_rate_hz, "state rate (--state-rate-hz)")?;
    if config.laps == 0 || config.laps > MAX_LAPS {
        return Err(SimError::InvalidConfig {
            field: "laps (--laps)".into(),
            value: config.laps as f64,
            need: format!(
                "1 to {MAX_LAPS} (the recording is held in memory, about 3 MB per lap at \
                 100 Hz): record a longer stint as several logs"
            ),
        });
    }
    let track = plant.track();
    let length = track.length_m();
    let total = config.laps as f64 * length;
    let margin = config
        .off_track_margin_m
        .unwrap_or(plant.chassis().half_track_m());
    let max_time = config.max_time_s.unwrap_or(total / 5.0);
    let dt = plant.dt_s();

    let mut rec = Recording::default();
    let mut lap_ends = Vec::new();
    let mut s_total: f64 = 0.0;
    let mut prev_s = plant.frenet().s;
    let mut max_abs_e_y: f64 = 0.0;
    let mut min_margin = f64::INFINITY;
    let stop = loop {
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
                let cmd = controller.control(t, &meas);
                if !(cmd.steer_rad.is_finite() && cmd.accel_m_s2.is_finite()) {
                    break StopReason::Diverged { t_s: t };
                }
                plant.issue(cmd);
                rec.control.push(ControlRecord {
                    t_s: t,
                    steer_rad: cmd.steer_rad,
                    accel_m_s2: cmd.accel_m_s2,
                });
                progress(s_total.min(total), total);
            }
        }
        if let Some(tr) = plant.step(rec_due && config.record_truth) {
            rec.truth.push(tr);
        }
        let x = *plant.state();
        if x.iter().any(|v| !v.is_finite()) {
            break StopReason::Diverged {
                t_s: plant.time_s(),
            };
        }
        let f = plant.frenet();
        let ds = track.ds_between(prev_s, f.s);
        prev_s = f.s;
        let s_before = s_total;
        s_total += ds;
        // Lap ends: interpolate the crossing time within the step.
        while s_total >= (lap_ends.len() + 1) as f64 * length {
            let boundary = (lap_ends.len() + 1) as f64 * length;
            let w = if s_total > s_before {
                (boundary - s_before) / (s_total - s_before)
            } else {
                1.0
            };
            lap_ends.push(t + w * dt);
        }
        max_abs_e_y = max_abs_e_y.max(f.e_y.abs());
        let (wl, wr) = (track.width_left(f.s), track.width_right(f.s));
        let inside = if f.e_y >= 0.0 { wl - f.e_y } else { wr + f.e_y };
        min_margin = min_margin.min(inside);
        let t_now = plant.time_s();
        if lap_ends.len() as u32 >= config.laps {
            break StopReason::Completed;
        }
        if inside < -margin {
            break StopReason::OffTrack {
                t_s: t_now,
                s_m: f.s,
                e_y_m: f.e_y,
            };
        }
        if f.e_psi(x[sx::PSI]).abs() > std::f64::consts::FRAC_PI_2 {
            break StopReason::Spun {
                t_s: t_now,
                s_m: f.s,
            };
        }
        if x[sx::VX] < 1.0 {
            break StopReason::Stalled {
                t_s: t_now,
                s_m: f.s,
            };
        }
        if t_now >= max_time {
            break StopReason::TimeLimit { t_s: t_now };
        }
    };
    progress(s_total.clamp(0.0, total), total);
    let mut lap_times = Vec::with_capacity(lap_ends.len());
    let mut t0 = 0.0;
    for &te in &lap_ends {
        lap_times.push(te - t0);
        t0 = te;
    }
    Ok(SimRun {
        recording: rec,
        lap_times_s: lap_times,
        stop,
        max_abs_e_y_m: max_abs_e_y,
        min_edge_margin_m: min_margin,
        distance_m: s_total,
        sim_time_s: plant.time_s(),
    })
}

/// Everything a baseline-driver run needs besides track, vehicle and effects.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BaselineConfig {
    /// Integration rate and seed.
    pub plant: super::plant::PlantConfig,
    /// Laps, rates, stop conditions.
    pub run: RunConfig,
    /// The driver.
    pub driver: super::driver::DriverConfig,
}

/// Drives `config.run.laps` laps of `track` with the baseline driver from a flying start at
/// `s = 0` (on the centre line at the profile's speed, in steady state).
pub fn run_baseline(
    track: &crate::track::Track,
    vehicle: &crate::vehicle::VehicleParams,
    effects: &super::EffectsConfig,
    config: &BaselineConfig,
    progress: &mut dyn FnMut(f64, f64),
) -> Result<SimRun, SimError> {
    let mut driver = super::driver::BaselineDriver::new(track, vehicle, &config.driver)?;
    let mut plant = Plant::new(track, vehicle, effects, &config.plant)?;
    let v0 = driver.profile().speed(0.0);
    plant.place(0.0, 0.0, v0, driver.initial_command(0.0));
    run(&mut plant, &mut driver, &config.run, progress)
}
