//! Which physical effects the plant has, and how strong they are.
//!
//! Owns [`EffectsConfig`]: one optional table per effect of `../shared/spec/EFFECTS.md` (same
//! identifiers, same parameter names) plus the plant-only extras `sensor_noise`,
//! `control_latency`, `brake_balance`, `steering_rate_limit` and `two_track_slip`. `None` = the effect is off.
//! Input: an `--effects` list or a TOML file ([`EffectsConfig::from_spec`]); output: a validated
//! configuration, [`EffectsConfig::resolved`] against a vehicle file.
//!
//! The default magnitudes ("the real car") live in `data/effects/default.toml`, compiled in; that
//! file documents every value and why.
//!
//! `--effects` syntax: comma-separated tokens. A list starting with `none` starts from
//! [`EffectsConfig::nominal`] (the plant equivalent of the nominal model of the vehicle file);
//! `default` or anything else starts from the defaults. `name` switches an effect on with its
//! default magnitudes, `name:k=v` switches it on and sets a parameter, a following `k=v` token
//! continues the previous effect (`steering_lag:tau_steer=0.08,delay=0.02`), `-name` switches it
//! off. A spec ending in `.toml` (or naming an existing file) is an effects file instead.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::SimError;
use crate::vehicle::VehicleParams;
// Effects whose plant parameters are exactly the model augmentation's share its type.
pub use crate::vehicle::{
    AeroDownforce, AeroDrag, CombinedSlip, PowerLimit, RollingResistance, SteeringOffset,
    TireRelaxation,
};

/// The default effects file (the "real car"), compiled in.
pub const DEFAULT_EFFECTS_TOML: &str = include_str!("../../data/effects/default.toml");

/// Every effect identifier, in the order they are listed and reported.
pub const EFFECT_NAMES: [&str; 17] = [
    "aero_downforce",
    "aero_drag",
    "rolling_resistance",
    "road_grade",
    "road_bank",
    "load_transfer_longitudinal",
    "tire_load_sensitivity",
    "combined_slip",
    "steering_lag",
    "steering_offset",
    "power_limit",
    "tire_relaxation",
    "sensor_noise",
    "control_latency",
    "brake_balance",
    "steering_rate_limit",
    "two_track_slip",
];

/// Parameters of each effect (for messages and `name:k=v` checks).
pub fn effect_params(name: &str) -> &'static [&'static str] {
    match name {
        "aero_downforce" => &["cl_a", "aero_balance_front"],
        "aero_drag" => &["cxw"],
        "rolling_resistance" => &["rx"],
        "road_grade" | "road_bank" | "two_track_slip" => &[],
        "load_transfer_longitudinal" => &["h_cg", "tau_susp"],
        "tire_load_sensitivity" => &["k_load", "track_width", "roll_share_front", "tau_susp"],
        "combined_slip" => &["ellipse_exponent"],
        "steering_lag" => &["tau_steer", "delay"],
        "steering_offset" => &["steer_offset"],
        "power_limit" => &["p_max"],
        "tire_relaxation" => &["sigma"],
        "sensor_noise" => &["pos", "psi", "vel", "yaw_rate", "accel"],
        "control_latency" => &["latency", "jitter"],
        "brake_balance" => &["front"],
        "steering_rate_limit" => &["rate_max"],
        _ => &[],
    }
}

/// Smallest suspension lag (s): the lag is integrated by RK4, stable for `dt / tau < 2.7`;
/// 0.01 s keeps `dt / tau <= 0.2` at 500 Hz, i.e. practically instantaneous.
pub const MIN_TAU_SUSP_S: f64 = 0.01;

/// `road_grade`: the slope `theta(s)` of the track's `z_m` column acts on the car.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadGrade {}

/// `road_bank`: the banking `phi(s)` of the track's `bank_rad` column acts on the car.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadBank {}

/// `load_transfer_longitudinal`: pitch load transfer through a first-order suspension lag.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadTransferLongitudinal {
    /// CoG height (m); `None`: the vehicle file's `chassis.h_cg_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h_cg: Option<f64>,
    /// Suspension lag (s, plant only).
    pub tau_susp: f64,
}

/// `tire_load_sensitivity`: lateral load transfer and load-dependent friction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TireLoadSensitivity {
    /// `k` in `mu = mu0 (1 - k (F_z - F_z0) / F_z0)` (1).
    pub k_load: f64,
    /// Track width of the lateral transfer (m); `None`: the vehicle file's
    /// `chassis.track_width_m`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub track_width: Option<f64>,
    /// Front share of the lateral transfer (1, plant only).
    pub roll_share_front: f64,
    /// Suspension lag (s, plant only).
    pub tau_susp: f64,
}

/// `steering_lag`: pure delay then first-order lag between command and road wheel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteeringLag {
    /// Lag time constant (s).
    pub tau_steer: f64,
    /// Pure delay (s).
    pub delay: f64,
}

/// `sensor_noise` (plant only): white Gaussian noise on the measured state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorNoise {
    /// Position (m, on x and y).
    pub pos: f64,
    /// Heading (rad).
    pub psi: f64,
    /// Velocity (m/s, on vx and vy).
    pub vel: f64,
    /// Yaw rate (rad/s).
    pub yaw_rate: f64,
    /// Acceleration (m/s^2, on ax and ay).
    pub accel: f64,
}

/// `control_latency` (plant only): each command acts `latency + jitter X` later, `X ~ Exp(1)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlLatency {
    /// Fixed part (s).
    pub latency: f64,
    /// Mean of the random part (s).
    pub jitter: f64,
}

/// `brake_balance` (plant only): front share of braking; without it all braking is on the rear.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrakeBalance {
    /// Front share (1); `None`: the vehicle file's `chassis.brake_balance_front`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub front: Option<f64>,
}

/// `steering_rate_limit` (plant only): steering rate limit and travel (lock).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteeringRateLimit {
    /// Largest road-wheel rate (rad/s); `None`: the vehicle file's
    /// `limits.steer_rate_max_rad_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_max: Option<f64>,
}

/// `two_track_slip` (plant only): each wheel's slip angle from the velocity at its own
/// position, so the inner and outer wheels of an axle differ (by `atan` of `r t/2` against
/// `vx`: 0.01-0.02 rad in a hairpin); off, every wheel takes the slip angle at its axle's
/// centre, as the single-track model does.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoTrackSlip {}

/// The plant's effects; `None` = off.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)] // each field is the effect of the same name (see its type)
pub struct EffectsConfig {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aero_downforce: Option<AeroDownforce>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aero_drag: Option<AeroDrag>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rolling_resistance: Option<RollingResistance>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road_grade: Option<RoadGrade>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub road_bank: Option<RoadBank>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_transfer_longitudinal: Option<LoadTransferLongitudinal>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tire_load_sensitivity: Option<TireLoadSensitivity>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub combined_slip: Option<CombinedSlip>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steering_lag: Option<SteeringLag>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steering_offset: Option<SteeringOffset>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub power_limit: Option<PowerLimit>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tire_relaxation: Option<TireRelaxation>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor_noise: Option<SensorNoise>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control_latency: Option<ControlLatency>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub brake_balance: Option<BrakeBalance>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steering_rate_limit: Option<SteeringRateLimit>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub two_track_slip: Option<TwoTrackSlip>,
}

fn default_table() -> toml::Table {
    DEFAULT_EFFECTS_TOML
        .parse::<toml::Table>()
        .expect("data/effects/default.toml is valid TOML")
}

impl EffectsConfig {
    /// Every effect off (not even the road grade): a bare two-track chassis with the vehicle
    /// file's drag and rolling resistance.
    pub fn off() -> Self {
        Self::default()
    }

    /// The "real car": every effect on at the magnitudes of `data/effects/default.toml`.
    pub fn real_car() -> Self {
        Self::from_table(default_table(), "data/effects/default.toml")
            .expect("data/effects/default.toml is a valid effects file")
    }

    /// The plant configuration equivalent to the nominal model of `vehicle`: every effect off
    /// except those the nominal model also has. The nominal model reads the track's grade, so
    /// `road_grade` stays on (it is zero on tracks without elevation); an `[effects.*]` table
    /// in the vehicle file switches on the plant effect of the same name with the file's
    /// magnitudes (`power_limit` for the built-in vehicle). The nominal model's load transfers
    /// are quasi-static, so they get the smallest suspension lag, and its combined-slip
    /// augmentation splits braking by `chassis.brake_balance_front`, so `brake_balance` comes on
    /// with it.
    pub fn nominal(vehicle: &VehicleParams) -> Self {
        let e = &vehicle.effects;
        let c = &vehicle.chassis;
        let l = vehicle.wheelbase_m();
        Self {
            aero_downforce: e.aero_downforce.map(|a| AeroDownforce {
                cl_a: a.cl_a,
                aero_balance_front: a.aero_balance_front,
            }),
            aero_drag: e.aero_drag.map(|a| AeroDrag { cxw: a.cxw }),
            rolling_resistance: e.rolling_resistance.map(|a| RollingResistance { rx: a.rx }),
            road_grade: Some(RoadGrade {}),
            road_bank: e.road_bank.as_ref().map(|_| RoadBank {}),
            load_transfer_longitudinal: e.load_transfer_longitudinal.map(|a| {
                LoadTransferLongitudinal {
                    h_cg: Some(a.h_cg),
                    tau_susp: MIN_TAU_SUSP_S,
                }
            }),
            tire_load_sensitivity: e.tire_load_sensitivity.map(|a| TireLoadSensitivity {
                k_load: a.k_load,
                track_width: Some(a.track_width),
                roll_share_front: c.lr_m / l,
                tau_susp: MIN_TAU_SUSP_S,
            }),
            combined_slip: e.combined_slip.map(|a| CombinedSlip {
                ellipse_exponent: a.ellipse_exponent,
            }),
            steering_lag: e.steering_lag.map(|a| SteeringLag {
                tau_steer: a.tau_steer,
                delay: a.delay,
            }),
            steering_offset: e.steering_offset.map(|a| SteeringOffset {
                steer_offset: a.steer_offset,
            }),
            power_limit: e.power_limit.map(|a| PowerLimit { p_max: a.p_max }),
            tire_relaxation: e.tire_relaxation.map(|a| TireRelaxation { sigma: a.sigma }),
            sensor_noise: None,
            control_latency: None,
            brake_balance: e.combined_slip.map(|_| BrakeBalance {
                front: Some(c.brake_balance_front),
            }),
            steering_rate_limit: None,
            two_track_slip: None,
        }
    }

    /// Parses an `--effects` value (see the module docs) or, if it names a `.toml` file or an
    /// existing file, reads that file. `vehicle` supplies the `none` base.
    pub fn from_spec(spec: &str, vehicle: &VehicleParams) -> Result<Self, SimError> {
        let spec_t = spec.trim();
        if spec_t.ends_with(".toml") || (!spec_t.is_empty() && Path::new(spec_t).is_file()) {
            return Self::from_file(Path::new(spec_t));
        }
        let err = |token: &str, message: String| SimError::EffectsSpec {
            spec: spec.to_string(),
            token: token.to_string(),
            message,
        };
        let defaults = default_table();
        let tokens: Vec<&str> = spec_t.split(',').map(str::trim).collect();
        let mut start = 0;
        let mut cur = match tokens.first().copied() {
            Some("none") => {
                start = 1;
                Self::nominal(vehicle).to_table()
            }
            Some("") if tokens.len() == 1 => {
                return Err(err(
                    "",
                    "empty: pass `default` (the real car), `none`, a list of effects or a TOML \
                     file"
                        .into(),
                ));
            }
            Some("default") if tokens.len() == 1 => return Ok(Self::real_car()),
            Some("default") => {
                start = 1;
                defaults.clone()
            }
            _ => defaults.clone(),
        };
        let mut prev: Option<String> = None;
        for &tok in &tokens[start..] {
            if tok.is_empty() {
                return Err(err(tok, "empty token (two commas in a row?)".into()));
            }
            if tok == "none" || tok == "default" {
                return Err(err(
                    tok,
                    format!("`{tok}` may only be the first token of the list"),
                ));
            }
            if let Some(name) = tok.strip_prefix('-') {
                check_name(name).map_err(|m| err(tok, m))?;
                cur.remove(name);
                prev = None;
                continue;
            }
            let (name, assignment) = match tok.split_once(':') {
                Some((n, rest)) => (n.trim(), Some(rest.trim())),
                None if tok.contains('=') => {
                    let Some(p) = prev.clone() else {
                        return Err(err(
                            tok,
                            "a parameter without an effect: write `effect:key=value`".into(),
                        ));
                    };
                    set_param(&mut cur, &p, tok).map_err(|m| err(tok, m))?;
                    continue;
                }
                None => (tok, None),
            };
            check_name(name).map_err(|m| err(tok, m))?;
            if !cur.contains_key(name) || assignment.is_none() {
                // Switching on by name gives the default magnitudes.
                let d = defaults
                    .get(name)
                    .cloned()
                    .unwrap_or(toml::Value::Table(toml::Table::new()));
                cur.insert(name.to_string(), d);
            }
            if let Some(a) = assignment {
                set_param(&mut cur, name, a).map_err(|m| err(tok, m))?;
            }
            prev = Some(name.to_string());
        }
        Self::from_table(cur, "--effects")
    }

    /// Reads an effects TOML file: a table per effect that is on; missing keys take the
    /// defaults of `data/effects/default.toml`.
    pub fn from_file(path: &Path) -> Result<Self, SimError> {
        let text = crate::artefact::read_text(path).map_err(|e| SimError::EffectsFile {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses effects TOML text (`path` names it in messages).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, SimError> {
        let ferr = |message: String| SimError::EffectsFile {
            path: path.to_path_buf(),
            message,
        };
        let user: toml::Table = text
            .parse()
            .map_err(|e| ferr(format!("not valid TOML: {e}")))?;
        let defaults = default_table();
        let mut merged = toml::Table::new();
        for (name, value) in user {
            check_name(&name).map_err(&ferr)?;
            let toml::Value::Table(t) = value else {
                return Err(ferr(format!(
                    "`{name}` must be a table (`[{name}]`), with the parameters {:?}",
                    effect_params(&name)
                )));
            };
            let mut d = match defaults.get(&name) {
                Some(toml::Value::Table(d)) => d.clone(),
                _ => toml::Table::new(),
            };
            for (k, v) in t {
                if !effect_params(&name).contains(&k.as_str()) {
                    return Err(ferr(format!(
                        "`{name}.{k}`: unknown parameter; `{name}` has {:?}",
                        effect_params(&name)
                    )));
                }
                d.insert(k, v);
            }
            merged.insert(name, toml::Value::Table(d));
        }
        Self::from_table(merged, &path.display().to_string())
    }

    fn to_table(&self) -> toml::Table {
        toml::Table::try_from(self).expect("effects serialise to TOML")
    }

    fn from_table(t: toml::Table, source_name: &str) -> Result<Self, SimError> {
        let c: Self = toml::Value::Table(t)
            .try_into()
            .map_err(|e: toml::de::Error| SimError::EffectsFile {
                path: source_name.into(),
                message: e.to_string(),
            })?;
        c.validate(source_name)?;
        Ok(c)
    }

    /// The same effects with every vehicle-file default (`h_cg`, `track_width`, `front`,
    /// `rate_max`) filled in from `vehicle`.
    pub fn resolved(&self, vehicle: &VehicleParams) -> Self {
        let c = &vehicle.chassis;
        let mut r = self.clone();
        if let Some(e) = &mut r.load_transfer_longitudinal {
            e.h_cg.get_or_insert(c.h_cg_m);
        }
        if let Some(e) = &mut r.tire_load_sensitivity {
            e.track_width.get_or_insert(c.track_width_m);
        }
        if let Some(e) = &mut r.brake_balance {
            e.front.get_or_insert(c.brake_balance_front);
        }
        if let Some(e) = &mut r.steering_rate_limit {
            e.rate_max
                .get_or_insert(vehicle.limits.steer_rate_max_rad_s);
        }
        r
    }

    /// Identifiers of the effects that are on, in [`EFFECT_NAMES`] order.
    pub fn names_on(&self) -> Vec<&'static str> {
        let t = self.to_table();
        EFFECT_NAMES
            .iter()
            .copied()
            .filter(|n| t.contains_key(*n))
            .collect()
    }

    /// Whether effect `name` is on.
    pub fn is_on(&self, name: &str) -> bool {
        self.names_on().contains(&name)
    }

    /// The effects that are on with their parameters, as a JSON object.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("effects serialise to JSON")
    }

    /// Checks every parameter's range; the error names `effect.parameter` and what is allowed.
    pub fn validate(&self, source_name: &str) -> Result<(), SimError> {
        let bad = |key: &str, value: f64, need: &str| -> Result<(), SimError> {
            Err(SimError::InvalidEffect {
                source_name: source_name.to_string(),
                key: key.to_string(),
                value,
                need: need.to_string(),
            })
        };
        let check = |key: &str, v: f64, lo: f64, hi: f64, need: &str| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                bad(key, v, need)
            }
        };
        if let Some(e) = &self.aero_downforce {
            check("aero_downforce.cl_a", e.cl_a, 0.0, 10.0, "in [0, 10] m^2")?;
            check(
                "aero_downforce.aero_balance_front",
                e.aero_balance_front,
                0.0,
                1.0,
                "a share in [0, 1]",
            )?;
        }
        if let Some(e) = &self.aero_drag {
            check("aero_drag.cxw", e.cxw, 0.0, 5.0, "in [0, 5] kg/m")?;
        }
        if let Some(e) = &self.rolling_resistance {
            check("rolling_resistance.rx", e.rx, 0.0, 1e4, "in [0, 10000] N")?;
        }
        let tau = |key: &str, v: f64| {
            check(
                key,
                v,
                MIN_TAU_SUSP_S,
                2.0,
                "a suspension lag in [0.01, 2] s (below 0.01 s the RK4 step is unstable)",
            )
        };
        if let Some(e) = &self.load_transfer_longitudinal {
            if let Some(h) = e.h_cg {
                check(
                    "load_transfer_longitudinal.h_cg",
                    h,
                    1e-3,
                    3.0,
                    "a CoG height in (0, 3] m",
                )?;
            }
            tau("load_transfer_longitudinal.tau_susp", e.tau_susp)?;
        }
        if let Some(e) = &self.tire_load_sensitivity {
            check(
                "tire_load_sensitivity.k_load",
                e.k_load,
                0.0,
                0.99,
                "in [0, 1)",
            )?;
            if let Some(w) = e.track_width {
                check(
                    "tire_load_sensitivity.track_width",
                    w,
                    0.3,
                    5.0,
                    "a track width in [0.3, 5] m",
                )?;
            }
            check(
                "tire_load_sensitivity.roll_share_front",
                e.roll_share_front,
                0.0,
                1.0,
                "a share in [0, 1]",
            )?;
            tau("tire_load_sensitivity.tau_susp", e.tau_susp)?;
        }
        if let Some(e) = &self.combined_slip {
            check(
                "combined_slip.ellipse_exponent",
                e.ellipse_exponent,
                1.0,
                10.0,
                "in [1, 10] (2 = ellipse)",
            )?;
        }
        if let Some(e) = &self.steering_lag {
            check(
                "steering_lag.tau_steer",
                e.tau_steer,
                0.0,
                2.0,
                "in [0, 2] s",
            )?;
            check("steering_lag.delay", e.delay, 0.0, 2.0, "in [0, 2] s")?;
        }
        if let Some(e) = &self.steering_offset {
            check(
                "steering_offset.steer_offset",
                e.steer_offset,
                -0.2,
                0.2,
                "an angle in radians, |offset| <= 0.2",
            )?;
        }
        if let Some(e) = &self.power_limit {
            check(
                "power_limit.p_max",
                e.p_max,
                1e3,
                1e7,
                "a power in [1e3, 1e7] W",
            )?;
        }
        if let Some(e) = &self.tire_relaxation {
            check(
                "tire_relaxation.sigma",
                e.sigma,
                0.0,
                5.0,
                "a length in [0, 5] m",
            )?;
        }
        if let Some(e) = &self.sensor_noise {
            for (k, v) in [
                ("pos", e.pos),
                ("psi", e.psi),
                ("vel", e.vel),
                ("yaw_rate", e.yaw_rate),
                ("accel", e.accel),
            ] {
                check(
                    &format!("sensor_noise.{k}"),
                    v,
                    0.0,
                    10.0,
                    "a standard deviation in [0, 10]",
                )?;
            }
        }
        if let Some(e) = &self.control_latency {
            check(
                "control_latency.latency",
                e.latency,
                0.0,
                1.0,
                "in [0, 1] s",
            )?;
            check("control_latency.jitter", e.jitter, 0.0, 1.0, "in [0, 1] s")?;
        }
        if let Some(e) = &self.brake_balance
            && let Some(f) = e.front
        {
            check("brake_balance.front", f, 0.0, 1.0, "a share in [0, 1]")?;
        }
        if let Some(e) = &self.steering_rate_limit
            && let Some(r) = e.rate_max
        {
            check(
                "steering_rate_limit.rate_max",
                r,
                1e-3,
                100.0,
                "a rate in (0, 100] rad/s",
            )?;
        }
        Ok(())
    }
}

fn check_name(name: &str) -> Result<(), String> {
    if EFFECT_NAMES.contains(&name) {
        Ok(())
    } else {
        Err(format!(
            "unknown effect `{name}`; the effects are: {}",
            EFFECT_NAMES.join(", ")
        ))
    }
}

/// Sets `key=value` of effect `name` in the table form of a configuration.
fn set_param(cur: &mut toml::Table, name: &str, assignment: &str) -> Result<(), String> {
    let Some((k, v)) = assignment.split_once('=') else {
        return Err(format!("expected `key=value` for `{name}`"));
    };
    let (k, v) = (k.trim(), v.trim());
    let params = effect_params(name);
    if !params.contains(&k) {
        return Err(if params.is_empty() {
            format!("`{name}` has no parameters (its profile comes from the track file)")
        } else {
            format!(
                "`{name}` has no parameter `{k}`; it has {}",
                params.join(", ")
            )
        });
    }
    let x: f64 = v
        .parse()
        .map_err(|_| format!("`{name}.{k}` = `{v}` is not a number"))?;
    let Some(toml::Value::Table(t)) = cur.get_mut(name) else {
        return Err(format!("`{name}` is off; switch it on first"));
    };
    t.insert(k.to_string(), toml::Value::Float(x));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn audi() -> VehicleParams {
        VehicleParams::builtin_default()
    }

    #[test]
    fn default_file_switches_every_effect_on() {
        let c = EffectsConfig::real_car();
        assert_eq!(c.names_on(), EFFECT_NAMES.to_vec());
        assert_eq!(c.aero_downforce.unwrap().cl_a, 1.2);
        assert_eq!(c.steering_lag.unwrap().delay, 0.01);
        // Vehicle-file defaults stay open until resolved.
        assert_eq!(c.load_transfer_longitudinal.unwrap().h_cg, None);
        let r = c.resolved(&audi());
        assert_eq!(r.load_transfer_longitudinal.unwrap().h_cg, Some(0.5136));
        assert_eq!(r.steering_rate_limit.unwrap().rate_max, Some(1.2));
        // Every parameter the defaults set is one effect_params lists.
        for (name, t) in default_table() {
            for k in t.as_table().unwrap().keys() {
                assert!(effect_params(&name).contains(&k.as_str()), "{name}.{k}");
            }
        }
    }

    #[test]
    fn spec_syntax() {
        let v = audi();
        let d = EffectsConfig::from_spec("default", &v).unwrap();
        assert_eq!(d, EffectsConfig::real_car());

        // `none` = the nominal model: grade (it reads the track's) and the file's power limit.
        let n = EffectsConfig::from_spec("none", &v).unwrap();
        assert_eq!(n.names_on(), vec!["road_grade", "power_limit"]);
        assert_eq!(n.power_limit.unwrap().p_max, 228000.0);

        // One effect with its default magnitudes.
        let a = EffectsConfig::from_spec("none,aero_downforce", &v).unwrap();
        assert_eq!(
            a.names_on(),
            vec!["aero_downforce", "road_grade", "power_limit"]
        );
        assert_eq!(a.aero_downforce, d.aero_downforce);

        // Parameters, continuation tokens, switching off.
        let s = EffectsConfig::from_spec(
            "aero_downforce:cl_a=2.4,steering_lag:tau_steer=0.08,delay=0.03,-sensor_noise",
            &v,
        )
        .unwrap();
        assert_eq!(s.aero_downforce.unwrap().cl_a, 2.4);
        assert_eq!(s.aero_downforce.unwrap().aero_balance_front, 0.45);
        assert_eq!(
            s.steering_lag.unwrap(),
            SteeringLag {
                tau_steer: 0.08,
                delay: 0.03
            }
        );
        assert!(s.sensor_noise.is_none());
        assert!(s.control_latency.is_some());
        let p = EffectsConfig::from_spec("none,power_limit:p_max=150000", &v).unwrap();
        assert_eq!(p.power_limit.unwrap().p_max, 150000.0);
        let b = EffectsConfig::from_spec("none,-road_grade,-power_limit", &v).unwrap();
        assert!(b.names_on().is_empty());
    }

    #[test]
    fn bad_specs_name_the_token_and_the_fix() {
        let v = audi();
        let cases = [
            ("none,aero_downfroce", "unknown effect `aero_downfroce`"),
            (
                "none,aero_downforce:cl=2",
                "has no parameter `cl`; it has cl_a",
            ),
            ("none,aero_downforce:cl_a=abc", "is not a number"),
            ("none,cl_a=2", "a parameter without an effect"),
            ("none,,aero_drag", "empty token"),
            ("aero_drag,none", "only be the first token"),
            ("none,road_grade:scale=2", "has no parameters"),
            ("none,aero_drag:cxw=-1", "`aero_drag.cxw` = -1"),
            ("none,tire_load_sensitivity:k_load=1.5", "in [0, 1)"),
            ("", "empty: pass `default`"),
            ("  ", "empty: pass `default`"),
        ];
        for (spec, want) in cases {
            let e = EffectsConfig::from_spec(spec, &v).unwrap_err().to_string();
            assert!(e.contains(want), "{spec}: got `{e}`, want `{want}`");
        }
    }

    #[test]
    fn toml_files_merge_with_the_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("fx.toml");
        std::fs::write(
            &p,
            "[aero_downforce]\ncl_a = 2\n\n[steering_lag]\ndelay = 0.05\n",
        )
        .unwrap();
        let c = EffectsConfig::from_spec(p.to_str().unwrap(), &audi()).unwrap();
        assert_eq!(c.names_on(), vec!["aero_downforce", "steering_lag"]);
        assert_eq!(c.aero_downforce.unwrap().cl_a, 2.0);
        assert_eq!(c.aero_downforce.unwrap().aero_balance_front, 0.45);
        assert_eq!(c.steering_lag.unwrap().tau_steer, 0.04);
        assert_eq!(c.steering_lag.unwrap().delay, 0.05);

        std::fs::write(&p, "[steering_lag]\ntau = 0.05\n").unwrap();
        let e = EffectsConfig::from_spec(p.to_str().unwrap(), &audi()).unwrap_err();
        assert!(
            e.to_string()
                .contains("`steering_lag.tau`: unknown parameter"),
            "{e}"
        );
        assert!(e.to_string().contains("fx.toml"), "{e}");
        let e = EffectsConfig::from_spec("/no/such/fx.toml", &audi()).unwrap_err();
        assert!(e.to_string().contains("/no/such/fx.toml"), "{e}");
    }
}
