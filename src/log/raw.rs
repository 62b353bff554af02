//! The in-memory raw log: what a reader returns and what a writer takes, before any processing.
//!
//! State and control samples keep their own time bases and rates (the simulator records state
//! at 100 Hz, control at 20 Hz); tabular files have one time base, so their control samples
//! share the state time stamps. Optional signals are `None` when the source lacks them.

use std::path::Path;

use super::LogError;

/// One state sample (`/vehicle/state`): SI units, body-frame velocities at the CoG.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    /// Time stamp (s).
    pub t: f64,
    /// CoG position x (m), track frame.
    pub x: f64,
    /// CoG position y (m), track frame.
    pub y: f64,
    /// Heading (rad), counter-clockwise from +x.
    pub psi: f64,
    /// Longitudinal body velocity (m/s).
    pub vx: f64,
    /// Lateral body velocity (m/s), positive to the left.
    pub vy: f64,
    /// Yaw rate (rad/s), positive counter-clockwise.
    pub yaw_rate: f64,
    /// Measured longitudinal acceleration (m/s^2), if recorded.
    pub ax: Option<f64>,
    /// Measured lateral acceleration (m/s^2), if recorded.
    pub ay: Option<f64>,
}

/// One control sample (`/vehicle/control`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlSample {
    /// Time stamp (s).
    pub t: f64,
    /// Front road-wheel steering angle actually applied (rad).
    pub steer: f64,
    /// Longitudinal acceleration command a_x (m/s^2).
    pub accel_cmd: f64,
    /// Pedal command in [-1, 1] (1), if recorded.
    pub pedal: Option<f64>,
}

/// A message of an extra channel (written, ignored by readers).
#[derive(Debug, Clone, PartialEq)]
pub struct ExtraMessage {
    /// Time stamp (s), used as the MCAP log time.
    pub t: f64,
    /// The message body.
    pub data: serde_json::Value,
}

/// An extra JSON channel (e.g. the simulator's `/pitwall/truth`), written but not read back.
#[derive(Debug, Clone, PartialEq)]
pub struct ExtraChannel {
    /// Topic, e.g. `/pitwall/truth`.
    pub topic: String,
    /// Schema name, e.g. `pitwall.truth`.
    pub schema_name: String,
    /// JSON Schema text; `None` writes a permissive `{"type":"object"}`.
    pub schema: Option<String>,
    /// Messages in time order.
    pub messages: Vec<ExtraMessage>,
}

/// A numeric column passed through from a tabular log, one value per state sample.
#[derive(Debug, Clone, PartialEq)]
pub struct ExtraColumn {
    /// Column name in the lap table.
    pub name: String,
    /// Values (NaN where missing), aligned with [`RawLog::state`].
    pub values: Vec<f64>,
}

/// A recorded log as read from a file, before alignment and resampling.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RawLog {
    /// State samples, strictly increasing in `t`.
    pub state: Vec<StateSample>,
    /// Control samples, strictly increasing in `t`, at their own rate.
    pub control: Vec<ControlSample>,
    /// Extra channels (writers write them, readers leave this empty).
    pub extra_channels: Vec<ExtraChannel>,
    /// Extra numeric columns of tabular logs, aligned with `state`.
    pub extra_columns: Vec<ExtraColumn>,
    /// True when control shares the state time base (tabular logs): samples are measured
    /// values, resampled linearly; false for separate command streams, held (ZOH).
    pub control_on_state_times: bool,
}

/// Signals of a state sample, in LOG_FORMAT order.
pub const STATE_SIGNALS: [&str; 7] = ["t", "x", "y", "psi", "vx", "vy", "yaw_rate"];
/// Signals of a control sample, in LOG_FORMAT order.
pub const CONTROL_SIGNALS: [&str; 3] = ["t", "steer", "accel_cmd"];

impl StateSample {
    /// The required values in [`STATE_SIGNALS`] order.
    pub fn required(&self) -> [f64; 7] {
        [
            self.t,
            self.x,
            self.y,
            self.psi,
            self.vx,
            self.vy,
            self.yaw_rate,
        ]
    }
}

impl ControlSample {
    /// The required values in [`CONTROL_SIGNALS`] order.
    pub fn required(&self) -> [f64; 3] {
        [self.t, self.steer, self.accel_cmd]
    }
}

impl RawLog {
    /// Number of messages (state + control).
    pub fn message_count(&self) -> usize {
        self.state.len() + self.control.len()
    }

    /// Checks the contract of LOG_FORMAT: required values finite, time stamps strictly
    /// increasing per stream, both streams non-empty. `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), LogError> {
        if self.state.is_empty() {
            return Err(LogError::Empty {
                path: path.to_path_buf(),
                what: "no state samples".into(),
            });
        }
        if self.control.is_empty() {
            return Err(LogError::Empty {
                path: path.to_path_buf(),
                what: "no control samples".into(),
            });
        }
        let state_t: Vec<f64> = self.state.iter().map(|s| s.t).collect();
        let control_t: Vec<f64> = self.control.iter().map(|c| c.t).collect();
        for (i, name) in STATE_SIGNALS.iter().enumerate() {
            let values: Vec<f64> = self.state.iter().map(|s| s.required()[i]).collect();
            check_finite(path, name, &values, &state_t)?;
        }
        for (i, name) in CONTROL_SIGNALS.iter().enumerate().skip(1) {
            let values: Vec<f64> = self.control.iter().map(|c| c.required()[i]).collect();
            check_finite(path, name, &values, &control_t)?;
        }
        let (state_name, control_name) = if self.control_on_state_times {
            ("rows", "rows")
        } else {
            ("state", "control")
        };
        check_increasing(path, state_name, &state_t)?;
        check_increasing(path, control_name, &control_t)?;
        Ok(())
    }
}

/// Fails on the first NaN/inf of `values`, counting them all.
pub fn check_finite(path: &Path, signal: &str, values: &[f64], t: &[f64]) -> Result<(), LogError> {
    let mut bad = values.iter().enumerate().filter(|(_, v)| !v.is_finite());
    if let Some((first, _)) = bad.next() {
        return Err(LogError::NonFinite {
            path: path.to_path_buf(),
            signal: signal.to_string(),
            count: 1 + bad.count(),
            first_index: first,
            first_t_s: t.get(first).copied().unwrap_or(f64::NAN),
        });
    }
    Ok(())
}

/// Fails unless `t` is strictly increasing (NaN time stamps are reported by [`check_finite`]).
pub fn check_increasing(path: &Path, stream: &str, t: &[f64]) -> Result<(), LogError> {
    check_finite(path, "t", t, t)?;
    for i in 1..t.len() {
        if t[i] == t[i - 1] {
            return Err(LogError::DuplicateTime {
                path: path.to_path_buf(),
                stream: stream.to_string(),
                index_prev: i - 1,
                index: i,
                t_s: t[i],
            });
        }
        if t[i] < t[i - 1] {
            return Err(LogError::NonMonotonic {
                path: path.to_path_buf(),
                stream: stream.to_string(),
                index: i,
                t_prev_s: t[i - 1],
                t_s: t[i],
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t: f64) -> StateSample {
        StateSample {
            t,
            x: 0.0,
            y: 0.0,
            psi: 0.0,
            vx: 1.0,
            vy: 0.0,
            yaw_rate: 0.0,
            ax: None,
            ay: None,
        }
    }

    fn control(t: f64) -> ControlSample {
        ControlSample {
            t,
            steer: 0.0,
            accel_cmd: 0.0,
            pedal: None,
        }
    }

    #[test]
    fn validate_reports_duplicates_backwards_and_nan() {
        let p = Path::new("x.mcap");
        let mut log = RawLog {
            state: vec![state(0.0), state(0.01), state(0.02)],
            control: vec![control(0.0)],
            ..Default::default()
        };
        log.validate(p).unwrap();
        log.state[2].t = 0.01;
        let e = log.validate(p).unwrap_err();
        assert!(matches!(e, LogError::DuplicateTime { index: 2, .. }), "{e}");
        log.state[2].t = 0.005;
        let e = log.validate(p).unwrap_err();
        assert!(matches!(e, LogError::NonMonotonic { index: 2, .. }), "{e}");
        log.state[2].t = 0.02;
        log.state[1].vy = f64::INFINITY;
        log.state[2].vy = f64::NAN;
        let e = log.validate(p).unwrap_err();
        assert!(
            matches!(&e, LogError::NonFinite { signal, count: 2, first_index: 1, .. } if signal == "vy"),
            "{e}"
        );
        assert!(e.to_string().contains("x.mcap"), "{e}");
    }
}
