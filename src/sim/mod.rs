//! The high-fidelity plant (a two-track car, richer than the nominal model), the baseline
//! driver, the closed loop any controller plugs into, and the recording of laps.
//!
//! Input: a [`crate::track::Track`], a vehicle parameter file ([`crate::vehicle::VehicleParams`],
//! read only for its values) and an [`EffectsConfig`]. Output: a [`SimRun`] (recording, lap
//! times, why it stopped), written by [`io::write_recording`] as MCAP/CSV/Parquet per
//! `../shared/spec/LOG_FORMAT.md`.
//!
//! ```text
//!  Controller ──Command──► Actuators ──(delta, a_x)──► TwoTrack (RK4, 500 Hz) ──► Truth
//!  (20 Hz)   latency, delay, lag,        per-wheel Pacejka, combined slip,   │
//!      ▲     rate limit, offset          load transfer, aero, grade, bank    ▼
//!      └────────────── Measurement (state + noise, Frenet) ◄──── Sensors ◄───┘
//! ```
//!
//! The plant shares no code with [`crate::vehicle::model`]: the chassis ([`plant`]), tyres
//! ([`tire`]), actuators ([`actuators`]) and sensors ([`sensors`]) are written here from the
//! physics. What it shares is the track and the vehicle file's numbers (mass, geometry, the
//! Pacejka `B, C, E, mu`, drag, rolling resistance), so that with [`EffectsConfig::nominal`]
//! (`--effects none`) its `vx', vy', yaw_rate'` match the nominal model's and every difference
//! in the default configuration comes from a named effect of `../shared/spec/EFFECTS.md`.
//!
//! Signals: `/vehicle/state` carries the measured state (noise when `sensor_noise` is on) at
//! 100 Hz; `/vehicle/control` the commands as issued at the controller rate. Its `steer` is the
//! commanded road-wheel angle: with `steering_lag`, `steering_offset`, `steering_rate_limit` or
//! `control_latency` on, the angle actually at the road wheels differs, and is on the truth
//! channel (`/pitwall/truth`, MCAP only) with the true state and its exact derivative.

pub mod actuators;
pub mod driver;
pub mod effects;
mod error;
pub mod io;
pub mod plant;
pub mod run;
pub mod sensors;
pub mod tire;

pub use actuators::{Actuators, Command};
pub use driver::{BaselineDriver, DriverConfig, SpeedProfile};
pub use effects::{EFFECT_NAMES, EffectsConfig};
pub use error::SimError;
pub use plant::{Forces, Inputs, Plant, PlantConfig, RoadSample, State, Truth, TwoTrack};
pub use run::{
    BaselineConfig, ControlRecord, Controller, Recording, RunConfig, SimRun, StopReason, run,
    run_baseline,
};
pub use sensors::Measurement;

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

#[cfg(test)]
mod tests;
