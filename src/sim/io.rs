//! Writing a [`Recording`]: the only file-touching part of `sim`. MCAP (JSON messages per
//! `../shared/spec/LOG_FORMAT.md`, plus the `/pitwall/truth` channel), CSV or Parquet by the
//! output's extension, through [`crate::log::write_log`] (atomic, byte-deterministic).

use std::path::Path;

use serde_json::{Map, Value, json};

use super::SimError;
use super::plant::{Truth, WHEELS, sx};
use super::run::Recording;
use super::wrap_angle;
use crate::artefact::Header;
use crate::log::{ControlSample, ExtraChannel, ExtraMessage, RawLog, StateSample};

/// Schema of logs the simulator writes (the header's `schema`).
pub const LOG_SCHEMA: &str = crate::log::write::LOG_SCHEMA;
/// Its version.
pub const LOG_VERSION: u32 = 1;
/// Topic of the true plant state.
pub const TRUTH_TOPIC: &str = "/pitwall/truth";
/// Schema name of truth messages.
pub const TRUTH_SCHEMA_NAME: &str = "pitwall.truth";

/// JSON Schema of `/pitwall/truth` messages.
pub const TRUTH_SCHEMA: &str = r#"{"type":"object","title":"pitwall.truth","description":"true plant state at the state rate, with the inputs acting from then on","properties":{"t":{"type":"number","description":"time (s)"},"x":{"type":"number","description":"CoG x (m)"},"y":{"type":"number","description":"CoG y (m)"},"psi":{"type":"number","description":"heading, wrapped (rad)"},"vx":{"type":"number","description":"m/s"},"vy":{"type":"number","description":"m/s"},"yaw_rate":{"type":"number","description":"rad/s"},"vx_dot":{"type":"number","description":"m/s^2"},"vy_dot":{"type":"number","description":"m/s^2"},"yaw_rate_dot":{"type":"number","description":"rad/s^2"},"steer":{"type":"number","description":"road-wheel angle acting (rad): command after latency, delay, lag, rate limit, offset"},"accel_cmd":{"type":"number","description":"acceleration demand acting at the car, after latency (m/s^2)"},"accel_eff":{"type":"number","description":"demand after the power limit (m/s^2)"},"s":{"type":"number","description":"arc length (m)"},"e_y":{"type":"number","description":"lateral offset (m)"},"e_psi":{"type":"number","description":"heading error (rad)"},"dfz_x":{"type":"number","description":"pitch load transfer front to rear (N)"},"dfz_yf":{"type":"number","description":"front roll load transfer left to right (N)"},"dfz_yr":{"type":"number","description":"rear roll load transfer left to right (N)"}},"patternProperties":{"^(fz|fx|fy|alpha|mu)_(fl|fr|rl|rr)$":{"type":"number","description":"per wheel: normal load, longitudinal and lateral force (N, wheel frame), slip angle (rad), friction (1)"}},"required":["t","x","y","psi","vx","vy","yaw_rate","steer","accel_cmd"]}"#;

/// The truth message of one sample.
pub fn truth_json(t: &Truth) -> Value {
    let x = &t.state;
    let d = &t.state_dot;
    let mut m = Map::new();
    let mut put = |k: &str, v: f64| {
        m.insert(k.to_string(), json!(v));
    };
    put("t", t.t_s);
    put("x", x[sx::X]);
    put("y", x[sx::Y]);
    put("psi", wrap_angle(x[sx::PSI]));
    put("vx", x[sx::VX]);
    put("vy", x[sx::VY]);
    put("yaw_rate", x[sx::R]);
    put("vx_dot", d[sx::VX]);
    put("vy_dot", d[sx::VY]);
    put("yaw_rate_dot", d[sx::R]);
    put("steer", t.steer_rad);
    put("accel_cmd", t.accel_cmd_m_s2);
    put("accel_eff", t.forces.accel_eff_m_s2);
    put("s", t.frenet.s);
    put("e_y", t.frenet.e_y);
    put("e_psi", t.e_psi_rad);
    put("dfz_x", x[sx::DFZ_X]);
    put("dfz_yf", x[sx::DFZ_YF]);
    put("dfz_yr", x[sx::DFZ_YR]);
    for (i, w) in WHEELS.iter().enumerate() {
        put(&format!("fz_{w}"), t.forces.fz_n[i]);
        put(&format!("fx_{w}"), t.forces.fx_n[i]);
        put(&format!("fy_{w}"), t.forces.fy_n[i]);
        put(&format!("alpha_{w}"), t.forces.alpha_rad[i]);
        put(&format!("mu_{w}"), t.forces.mu[i]);
    }
    Value::Object(m)
}

/// The recording as a LOG_FORMAT raw log (truth as an extra channel when recorded).
pub fn to_raw_log(rec: &Recording) -> RawLog {
    let state = rec
        .state
        .iter()
        .map(|m| StateSample {
            t: m.t_s,
            x: m.x_m,
            y: m.y_m,
            psi: m.psi_rad,
            vx: m.vx_m_s,
            vy: m.vy_m_s,
            yaw_rate: m.yaw_rate_rad_s,
            ax: Some(m.ax_m_s2),
            ay: Some(m.ay_m_s2),
        })
        .collect();
    let control = rec
        .control
        .iter()
        .map(|c| ControlSample {
            t: c.t_s,
            steer: c.steer_rad,
            accel_cmd: c.accel_m_s2,
            pedal: None,
        })
        .collect();
    let extra_channels = if rec.truth.is_empty() {
        Vec::new()
    } else {
        vec![ExtraChannel {
            topic: TRUTH_TOPIC.into(),
            schema_name: TRUTH_SCHEMA_NAME.into(),
            schema: Some(TRUTH_SCHEMA.into()),
            messages: rec
                .truth
                .iter()
                .map(|t| ExtraMessage {
                    t: t.t_s,
                    data: truth_json(t),
                })
                .collect(),
        }]
    };
    RawLog {
        state,
        control,
        extra_channels,
        extra_columns: Vec::new(),
        control_on_state_times: false,
    }
}

/// Writes `rec` to `path` (`.mcap`, `.csv` or `.parquet`) with `header`, atomically. CSV and
/// Parquet have no truth channel (one time base, LOG_FORMAT columns only).
pub fn write_recording(path: &Path, rec: &Recording, header: &Header) -> Result<(), SimError> {
    if rec.state.is_empty() || rec.control.is_empty() {
        return Err(SimError::Write {
            path: path.to_path_buf(),
            message: "nothing was recorded (the run ended before its first sample)".into(),
        });
    }
    crate::log::write_log(path, &to_raw_log(rec), header).map_err(|e| SimError::Log(Box::new(e)))
}
